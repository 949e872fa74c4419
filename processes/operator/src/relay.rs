//! The page's buttons as requests to the supervisor: each press is sent over the operator
//! control service, and its answer (or its absence) handed back to the HTTP thread waiting.

use crate::server::{ActionCall, ActionError, ACTION_TIMEOUT};
use pepper_shared_types::ipc::{PendingRequest, RequestClient};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{OperatorReply, OperatorRequest};
use serde_json::json;
use std::sync::mpsc::{Receiver, Sender};
use std::time::Instant;

/// A press sent to the supervisor and not answered yet.
pub struct InFlight {
    pub pending: PendingRequest<OperatorRequest, OperatorReply>,
    pub request_id: u64,
    pub reply: Sender<Result<serde_json::Value, ActionError>>,
    pub deadline: Instant,
}

/// Sends each button press to the supervisor; a press that cannot be sent is answered at once.
pub fn forward_actions(
    actions: &Receiver<ActionCall>,
    control: Option<&RequestClient<OperatorRequest, OperatorReply>>,
    in_flight: &mut Vec<InFlight>,
    next_request: &mut u64,
    now: Instant,
) {
    while let Ok(call) = actions.try_recv() {
        let Some(client) = control else {
            let _ = call
                .reply
                .send(Err(ActionError::Refused("the page is read-only".into())));
            continue;
        };
        if client.server_count() == 0 {
            let _ = call.reply.send(Err(ActionError::Unavailable(
                "the supervisor is not answering".into(),
            )));
            continue;
        }
        *next_request += 1;
        let req = OperatorRequest::new(call.action, *next_request, monotonic_ns());
        match client.send(&req) {
            Ok(pending) => {
                log::info!("operator page: {} sent to the supervisor", call.action.name());
                in_flight.push(InFlight {
                    pending,
                    request_id: *next_request,
                    reply: call.reply,
                    deadline: now + ACTION_TIMEOUT,
                });
            }
            // Too many presses in flight (the service bounds them) or no link.
            Err(e) => {
                let _ = call
                    .reply
                    .send(Err(ActionError::Unavailable(format!("not sent: {e}"))));
            }
        }
    }
}

/// Hands the supervisor's replies to the waiting HTTP threads; drops those past their deadline.
pub fn collect_replies(
    control: Option<&RequestClient<OperatorRequest, OperatorReply>>,
    in_flight: &mut Vec<InFlight>,
    now: Instant,
) {
    let Some(client) = control else { return };
    in_flight.retain(|f| match client.receive(&f.pending) {
        Ok(Some(r)) => {
            let answer = match r.validate() {
                Ok(_) if r.request_id != f.request_id => {
                    Err(ActionError::Unavailable("a reply to another request".into()))
                }
                Ok(mode) if r.accepted == 1 => Ok(json!({"ok": true, "mode": mode.name()})),
                Ok(_) => Err(ActionError::Refused(r.reason_text())),
                Err(e) => Err(ActionError::Unavailable(format!("malformed reply: {e:?}"))),
            };
            let _ = f.reply.send(answer);
            false
        }
        Ok(None) if now < f.deadline => true,
        Ok(None) => {
            let _ = f.reply.send(Err(ActionError::Unavailable(
                "no answer from the supervisor".into(),
            )));
            false
        }
        Err(e) => {
            let _ = f.reply.send(Err(ActionError::Unavailable(e.to_string())));
            false
        }
    });
}
