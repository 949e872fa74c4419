//! How planning learns the end of a pick whose result it never got (it restarted, hwio died,
//! the answer was unreadable): from hwio's pick journal (docs/planning.md, "Picks settled from
//! hwio's journal"). Plain logic; the driver feeds it the journal and the arm states.
//!
//! - the journal has the pick's end: that is the outcome;
//! - the journal has the pick open: hwio (or the hwio after it, on recovery) is finishing it:
//!   wait, however long (every hwio finishes the open pick it finds at start, so an open pick
//!   only lasts while hwio is down or held in a safe stop; calling it `unknown` meanwhile
//!   would lose a fruit that is about to go into the basket);
//! - the journal does not have it, and hwio has since published an idle arm state long after
//!   the pick was lost: hwio never took it, nothing moved: `refused`;
//! - otherwise wait, and after `give_up_ns` the end is `unknown` (the spot is frozen as possibly
//!   picked).

use pepper_hwio::journal::JournalView;
use pepper_shared_types::{PickOutcome, PICK_PHASES_TIMED};

/// The reason of an attempt hwio never took.
pub const NEVER_REACHED_HWIO: &str = "never reached hwio (not in its pick journal)";

/// An idle arm state this long after a pick was lost shows that hwio has read every request
/// sent before the loss (it drains its request queue every loop, at least every 20 ms).
pub const IDLE_PROOF_NS: u64 = 500_000_000;

/// What to do with an attempt whose end planning does not know.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    Settle {
        outcome: PickOutcome,
        reason: String,
        phase_duration_ns: [u64; PICK_PHASES_TIMED],
    },
    /// Not yet: why (for the log).
    Wait(String),
}

/// The verdict for `request_id`, lost (unknown to this planning process) since `lost_since_ns`.
/// `idle_arm_ns`: the time of hwio's latest arm state with no pick in progress. `journal`:
/// the journal as just read, or why it could not be.
pub fn verdict(
    journal: Result<&JournalView, &str>,
    request_id: u64,
    lost_since_ns: u64,
    idle_arm_ns: Option<u64>,
    now_ns: u64,
    give_up_ns: u64,
) -> Verdict {
    let timed_out = now_ns.saturating_sub(lost_since_ns) >= give_up_ns;
    let unknown = |why: String| Verdict::Settle {
        outcome: PickOutcome::Unknown,
        reason: why,
        phase_duration_ns: [0; PICK_PHASES_TIMED],
    };
    let journal = match journal {
        Ok(j) => j,
        Err(e) if timed_out => return unknown(format!("hwio's pick journal unreadable: {e}")),
        Err(e) => return Verdict::Wait(format!("hwio's pick journal unreadable ({e})")),
    };
    match journal.get(request_id) {
        Some(p) => match &p.finished {
            Some(f) => Verdict::Settle {
                outcome: f.outcome,
                reason: f.reason.clone(),
                phase_duration_ns: f.phase_duration_ns,
            },
            None => Verdict::Wait(format!(
                "hwio is finishing it (last phase {}, the jaws {})",
                p.last_phase.map_or("none yet", pepper_hwio::journal::phase_word),
                if p.holding { "holding a fruit" } else { "empty" }
            )),
        },
        None if idle_arm_ns.is_some_and(|t| t >= lost_since_ns.saturating_add(IDLE_PROOF_NS)) => {
            Verdict::Settle {
                outcome: PickOutcome::Refused,
                reason: NEVER_REACHED_HWIO.into(),
                phase_duration_ns: [0; PICK_PHASES_TIMED],
            }
        }
        None if timed_out => unknown(format!(
            "neither a result nor a record in hwio's pick journal within {} s",
            give_up_ns / 1_000_000_000
        )),
        None => Verdict::Wait("not in hwio's pick journal yet; waiting for hwio to be idle".into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pepper_hwio::journal::JournalEntry;

    const S: u64 = 1_000_000_000;

    fn journal(entries: &[JournalEntry]) -> JournalView {
        let mut text = Vec::new();
        for e in entries {
            text.extend(serde_json::to_vec(e).unwrap());
            text.push(b'\n');
        }
        JournalView::parse(&text)
    }

    fn accepted(id: u64) -> JournalEntry {
        JournalEntry::Accepted {
            request_id: id,
            track_id: 1,
            target_base_mm: [0.0; 3],
            unix_ms: 0,
        }
    }

    #[test]
    fn the_journal_decides_and_only_silence_is_unknown() {
        let done = JournalEntry::Finished {
            request_id: 5,
            outcome: "success".into(),
            reason: "in the basket".into(),
            phase_duration_ns: [7; PICK_PHASES_TIMED],
            unix_ms: 0,
        };
        let j = journal(&[accepted(5), done]);
        let v = verdict(Ok(&j), 5, 10 * S, None, 11 * S, 120 * S);
        assert_eq!(
            v,
            Verdict::Settle {
                outcome: PickOutcome::Success,
                reason: "in the basket".into(),
                phase_duration_ns: [7; PICK_PHASES_TIMED]
            }
        );
        // Open in the journal: hwio is finishing it, however idle it looks...
        let j = journal(&[
            accepted(6),
            JournalEntry::Phase {
                request_id: 6,
                phase: "retreat".into(),
            },
            JournalEntry::Jaws {
                request_id: 6,
                holding: true,
            },
        ]);
        match verdict(Ok(&j), 6, 10 * S, Some(20 * S), 21 * S, 120 * S) {
            Verdict::Wait(why) => assert!(why.contains("retreat") && why.contains("holding"), "{why}"),
            v => panic!("{v:?}"),
        }
        // ... and past the give-up time too: its end will come.
        assert!(matches!(
            verdict(Ok(&j), 6, 10 * S, None, 1310 * S, 120 * S),
            Verdict::Wait(_)
        ));
        // Not in the journal: refused once hwio was seen idle well after the loss, not before.
        let empty = JournalView::default();
        assert!(matches!(
            verdict(Ok(&empty), 7, 10 * S, Some(10 * S + 100_000_000), 11 * S, 120 * S),
            Verdict::Wait(_)
        ));
        assert_eq!(
            verdict(Ok(&empty), 7, 10 * S, Some(11 * S), 11 * S, 120 * S),
            Verdict::Settle {
                outcome: PickOutcome::Refused,
                reason: NEVER_REACHED_HWIO.into(),
                phase_duration_ns: [0; PICK_PHASES_TIMED]
            }
        );
        assert!(matches!(
            verdict(Ok(&empty), 7, 10 * S, None, 200 * S, 120 * S),
            Verdict::Settle {
                outcome: PickOutcome::Unknown,
                ..
            }
        ));
        assert!(matches!(
            verdict(Err("EIO"), 7, 10 * S, Some(30 * S), 30 * S, 120 * S),
            Verdict::Wait(_)
        ));
        assert!(matches!(
            verdict(Err("EIO"), 7, 10 * S, Some(30 * S), 300 * S, 120 * S),
            Verdict::Settle {
                outcome: PickOutcome::Unknown,
                ..
            }
        ));
    }
}
