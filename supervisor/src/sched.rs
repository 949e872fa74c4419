//! What the kernel says a silent stage was doing: a stage that stopped beating because it was
//! waiting for the machine (a CPU, the disk: a loaded machine) is not hung, one that was
//! stopped, asleep or spinning is. Read from `/proc/PID/schedstat` (time on a CPU and time waiting in the run queue, in ns,
//! of the main thread, which is the one that beats) and `/proc/PID/stat` (the state letter).

use std::time::Duration;

/// Scheduler counters of one thread at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SchedSample {
    /// Time spent on a CPU, ns.
    pub run_ns: u64,
    /// Time spent runnable but waiting for a CPU, ns.
    pub wait_ns: u64,
}

/// The counters of the main thread of `pid`; `None` when unreadable (gone, or a kernel without
/// schedstat), which means no grace.
pub fn sample(pid: u32) -> Option<SchedSample> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/schedstat")).ok()?;
    parse_schedstat(&text)
}

/// `run_ns wait_ns timeslices`.
pub fn parse_schedstat(text: &str) -> Option<SchedSample> {
    let mut it = text.split_whitespace().map(|v| v.parse::<u64>().ok());
    Some(SchedSample {
        run_ns: it.next()??,
        wait_ns: it.next()??,
    })
}

/// The state letter of `pid` (`R` running, `S` sleeping, `D` disk wait, `T` stopped, ...).
pub fn state(pid: u32) -> Option<char> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name is in parentheses and may contain anything: the state follows the last ')'.
    text.rsplit_once(')')?.1.trim_start().chars().next()
}

/// Whether a stage silent for `silence` is starved rather than hung, from its counters at its
/// last beat and now and its state now: it ran for less than a tenth of the silence, and it
/// waits for the machine now (`R`: runnable, for a CPU; `D`: a disk wait, a commit's fsync on a
/// busy disk) or spent at least half of the silence waiting for a CPU (it got one a moment ago
/// and is in a short call). A loop that beats needs well under a millisecond per pass, so one
/// that ran longer without beating is spinning; a stopped one (`T`: SIGSTOP) never counts, and
/// one asleep (`S`: a deadlock, a call that does not return) that did not wait for a CPU does
/// not either. (The kernel adds a run-queue wait to the counters only when the wait ends: a
/// stage starved right now shows `R` with neither counter moved.)
pub fn starved(at_beat: SchedSample, now: SchedSample, state: char, silence: Duration) -> bool {
    let silence_ns = u64::try_from(silence.as_nanos()).unwrap_or(u64::MAX);
    let (Some(run), Some(wait)) = (
        now.run_ns.checked_sub(at_beat.run_ns),
        now.wait_ns.checked_sub(at_beat.wait_ns),
    ) else {
        return false;
    };
    let waits_now = matches!(state, 'R' | 'D');
    let waited = wait.saturating_mul(2) >= silence_ns && !matches!(state, 'T' | 't' | 'Z' | 'X');
    run.saturating_mul(10) < silence_ns && (waits_now || waited)
}

/// `run 1.2 ms, run-queue wait 41.0 ms` between two samples, for the log.
pub fn describe(at_beat: SchedSample, now: SchedSample) -> String {
    let ms = |ns: u64| ns as f64 / 1e6;
    format!(
        "run {:.1} ms, run-queue wait {:.1} ms",
        ms(now.run_ns.saturating_sub(at_beat.run_ns)),
        ms(now.wait_ns.saturating_sub(at_beat.wait_ns))
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn s(run_ms: u64, wait_ms: u64) -> SchedSample {
        SchedSample {
            run_ns: run_ms * MS,
            wait_ns: wait_ms * MS,
        }
    }

    #[test]
    fn schedstat_parses_and_reads_for_this_process() {
        assert_eq!(
            parse_schedstat("12 34 5\n"),
            Some(SchedSample {
                run_ns: 12,
                wait_ns: 34
            })
        );
        assert_eq!(parse_schedstat("12"), None);
        assert_eq!(parse_schedstat("a b c"), None);
        let me = std::process::id();
        assert!(sample(me).is_some_and(|s| s.run_ns > 0), "schedstat of this test");
        assert!(state(me).is_some_and(|c| c.is_ascii_uppercase()));
    }

    #[test]
    fn only_a_stage_waiting_for_a_cpu_is_starved() {
        let silence = Duration::from_millis(50);
        let at = s(100, 100);
        assert!(starved(at, s(100, 100), 'R', silence), "in the run queue now");
        assert!(starved(at, s(101, 140), 'R', silence), "waited 40 ms, ran 1 ms");
        assert!(starved(at, s(101, 110), 'D', silence), "a slow fsync");
        assert!(
            starved(at, s(101, 133), 'S', silence),
            "waited 33 ms, now in a short call"
        );
        // SIGSTOP, a deadlock or a call that does not return, a zombie.
        for state in ['T', 't', 'S', 'Z'] {
            assert!(!starved(at, s(100, 100), state, silence), "{state}");
        }
        assert!(!starved(at, s(101, 140), 'T', silence), "stopped after a wait");
        // Spinning: ran 20 ms without beating.
        assert!(!starved(at, s(120, 130), 'R', silence));
        // Counters that went backwards (another process under a reused pid) never grant grace.
        assert!(!starved(s(500, 500), s(1, 1), 'R', silence));
    }
}
