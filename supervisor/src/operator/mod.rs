//! The supervisor's side of the operator page. The page itself is the stage `pepper-operator`
//! (processes/operator); its buttons arrive here as requests on `operator_control`, which the
//! supervision loop answers without ever waiting on the page: a bounded number per pass,
//! non-blocking. The supervisor decides ([`control::Control`]) and publishes the safety
//! commands on its own safety publisher.

pub mod control;

use crate::safety::SafeState;
use control::Control;
use pepper_shared_types::ipc::{IpcError, RequestServer};
use pepper_shared_types::{OperatorMode, OperatorReply, OperatorRequest, SafetyCommandKind};

/// Requests answered per pass of the supervision loop: a flood is served slowly, never by
/// starving supervision (the service itself bounds the requests in flight per client).
pub const REQUESTS_PER_POLL: usize = 4;

/// The control service's server and the button state machine.
pub struct OperatorDesk {
    server: RequestServer<OperatorRequest, OperatorReply>,
    control: Control,
    pub answered: u64,
    pub malformed: u64,
}

impl OperatorDesk {
    pub fn new(
        node: &iceoryx2::prelude::Node<pepper_shared_types::ipc::Svc>,
        ns: &str,
    ) -> Result<Self, IpcError> {
        Ok(Self {
            server: RequestServer::new(node, &pepper_shared_types::operator_control(ns))?,
            control: Control::default(),
            answered: 0,
            malformed: 0,
        })
    }

    pub fn mode(&self) -> OperatorMode {
        self.control.mode()
    }

    /// Whether the operator holds the arm stopped: the supervisor's own resume waits for it.
    pub fn holds(&self) -> bool {
        self.control.holds()
    }

    /// A pending pause takes hold once the arm is idle.
    pub fn on_arm_state(&mut self, safety: &mut SafeState) {
        let arm = safety.latest_arm();
        for kind in self.control.on_arm_state(arm.as_ref()) {
            safety.publish_operator(kind, "operator pause: the pick ended");
        }
    }

    /// Answers the waiting requests (at most [`REQUESTS_PER_POLL`]); never blocks.
    pub fn poll(&mut self, safety: &mut SafeState, all_healthy: bool) {
        for _ in 0..REQUESTS_PER_POLL {
            let active = match self.server.receive() {
                Ok(Some(a)) => a,
                Ok(None) => return,
                Err(e) => {
                    log::warn!("operator control: {e}");
                    return;
                }
            };
            let req = *active.payload();
            let reply = match req.validate() {
                Ok(action) => {
                    let arm = safety.latest_arm();
                    match self.control.act(action, arm.as_ref(), all_healthy) {
                        Ok(kinds) => {
                            for kind in kinds {
                                // A resume over the supervisor's own stop is the supervisor's to
                                // send: it resumes by itself once the hold is released.
                                if kind == SafetyCommandKind::Resume && safety.is_stopped() {
                                    log::info!(
                                        "operator start: the supervisor resumes once its own stop ends"
                                    );
                                    continue;
                                }
                                safety.publish_operator(kind, &format!("operator {}", action.name()));
                            }
                            OperatorReply::new(req.request_id, Ok(()), self.control.mode())
                        }
                        Err(control::Conflict(why)) => {
                            log::warn!("operator {} refused: {why}", action.name());
                            OperatorReply::new(req.request_id, Err(&why), self.control.mode())
                        }
                    }
                }
                Err(reason) => {
                    self.malformed += 1;
                    OperatorReply::new(
                        req.request_id,
                        Err(&format!("malformed request: {reason:?}")),
                        self.control.mode(),
                    )
                }
            };
            if let Err(e) = self.server.respond(&active, &reply) {
                log::warn!("operator control: reply not sent: {e}");
            }
            self.answered += 1;
        }
    }
}
