//! hwio's pick journal: a durable record of every pick hwio executes, so that a pick's end
//! survives the death of any process (docs/hwio.md, "The pick journal").
//!
//! One JSON object per line, appended and `fdatasync`ed before hwio goes on: `accepted` before
//! the first motion of a pick, `phase` as each phase begins, `jaws` when a close or a release
//! changes what the jaws hold, `finished` with the outcome. A pick with `accepted` and no
//! `finished` was interrupted (hwio died or a safe stop left a fruit in the jaws); the next hwio
//! finishes it on recovery, and planning settles its harvest-log attempts from here.
//!
//! The reader ignores a torn last line (a write cut short by a crash) and counts any other line
//! it cannot read; hwio opens the file owner-only and compacts it at start once it is large.

use pepper_shared_types::{PickOutcome, PickPhase, PICK_PHASES_TIMED};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Compaction starts past this size (a harvest day writes about 2 KB per pick).
const COMPACT_ABOVE_BYTES: u64 = 4 << 20;
/// Finished picks kept by a compaction (open ones are always kept).
const KEEP_FINISHED: usize = 2000;

/// One line of the journal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum JournalEntry {
    /// hwio took the request; nothing has moved for it yet.
    Accepted {
        request_id: u64,
        track_id: u64,
        target_base_mm: [f64; 3],
        unix_ms: i64,
    },
    /// A phase of the cycle (or of its recovery) begins.
    Phase { request_id: u64, phase: String },
    /// The jaws hold a fruit (after a close that gripped) or no longer do (after a release).
    Jaws { request_id: u64, holding: bool },
    /// The pick's end: what planning records.
    Finished {
        request_id: u64,
        outcome: String,
        reason: String,
        phase_duration_ns: [u64; PICK_PHASES_TIMED],
        unix_ms: i64,
    },
}

impl JournalEntry {
    pub fn request_id(&self) -> u64 {
        match self {
            JournalEntry::Accepted { request_id, .. }
            | JournalEntry::Phase { request_id, .. }
            | JournalEntry::Jaws { request_id, .. }
            | JournalEntry::Finished { request_id, .. } => *request_id,
        }
    }
}

/// The outcome names of the journal (the harvest log uses the same words).
pub fn outcome_word(o: PickOutcome) -> &'static str {
    match o {
        PickOutcome::Success => "success",
        PickOutcome::Failed => "failed",
        PickOutcome::Aborted => "aborted",
        PickOutcome::Refused => "refused",
        PickOutcome::Unknown => "unknown",
    }
}

pub fn parse_outcome(s: &str) -> Option<PickOutcome> {
    [
        PickOutcome::Success,
        PickOutcome::Failed,
        PickOutcome::Aborted,
        PickOutcome::Refused,
        PickOutcome::Unknown,
    ]
    .into_iter()
    .find(|o| outcome_word(*o) == s)
}

/// The phase names of the journal.
pub fn phase_word(p: PickPhase) -> &'static str {
    match p {
        PickPhase::Idle => "idle",
        PickPhase::MoveToApproach => "move_to_approach",
        PickPhase::Opening => "opening",
        PickPhase::Advance => "advance",
        PickPhase::CutAndGrip => "cut_and_grip",
        PickPhase::Retreat => "retreat",
        PickPhase::MoveToUnload => "move_to_unload",
        PickPhase::Release => "release",
        PickPhase::ReturnHome => "return_home",
        PickPhase::SafeStop => "safe_stop",
    }
}

pub fn parse_phase(s: &str) -> Option<PickPhase> {
    (0..16)
        .filter_map(PickPhase::from_u32)
        .find(|p| phase_word(*p) == s)
}

/// How a journaled pick ended.
#[derive(Debug, Clone, PartialEq)]
pub struct FinishedPick {
    pub outcome: PickOutcome,
    pub reason: String,
    pub phase_duration_ns: [u64; PICK_PHASES_TIMED],
}

/// Everything the journal says about one pick.
#[derive(Debug, Clone, PartialEq)]
pub struct JournaledPick {
    pub request_id: u64,
    pub track_id: u64,
    pub target_base_mm: [f64; 3],
    /// The last phase that began (None: accepted, nothing moved yet).
    pub last_phase: Option<PickPhase>,
    /// The jaws hold this pick's fruit.
    pub holding: bool,
    /// A close gripped during this pick.
    pub gripped: bool,
    /// A release let the gripped fruit go.
    pub released: bool,
    pub finished: Option<FinishedPick>,
}

/// The journal as read back.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JournalView {
    picks: HashMap<u64, JournaledPick>,
    /// Request ids in the order they were accepted.
    order: Vec<u64>,
    /// Lines that could not be read (a torn last line is not counted).
    pub bad_lines: usize,
}

impl JournalView {
    /// Reads the journal; a missing file is an empty journal.
    pub fn read(path: &Path) -> std::io::Result<Self> {
        match std::fs::read(path) {
            Ok(bytes) => Ok(Self::parse(&bytes)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Self::default()),
            Err(e) => Err(e),
        }
    }

    /// Parses journal text; never panics on any input.
    pub fn parse(bytes: &[u8]) -> Self {
        let mut v = Self::default();
        let complete = match bytes.iter().rposition(|b| *b == b'\n') {
            Some(end) => &bytes[..=end],
            // No newline at all: nothing complete (a first write cut short).
            None => &[],
        };
        for line in complete.split(|b| *b == b'\n') {
            if line.iter().all(u8::is_ascii_whitespace) {
                continue;
            }
            match serde_json::from_slice::<JournalEntry>(line) {
                Ok(e) => v.apply(e),
                Err(_) => v.bad_lines += 1,
            }
        }
        v
    }

    fn apply(&mut self, e: JournalEntry) {
        if let JournalEntry::Accepted {
            request_id,
            track_id,
            target_base_mm,
            ..
        } = e
        {
            if !self.picks.contains_key(&request_id) {
                self.order.push(request_id);
            }
            self.picks.insert(
                request_id,
                JournaledPick {
                    request_id,
                    track_id,
                    target_base_mm,
                    last_phase: None,
                    holding: false,
                    gripped: false,
                    released: false,
                    finished: None,
                },
            );
            return;
        }
        let Some(p) = self.picks.get_mut(&e.request_id()) else {
            // A record without its acceptance (cut away by hand?): nothing to attach it to.
            self.bad_lines += 1;
            return;
        };
        match e {
            JournalEntry::Accepted { .. } => {}
            JournalEntry::Phase { phase, .. } => match parse_phase(&phase) {
                Some(ph) => p.last_phase = Some(ph),
                None => self.bad_lines += 1,
            },
            JournalEntry::Jaws { holding, .. } => {
                if holding {
                    p.gripped = true;
                } else if p.holding {
                    p.released = true;
                }
                p.holding = holding;
            }
            JournalEntry::Finished {
                outcome,
                reason,
                phase_duration_ns,
                ..
            } => match parse_outcome(&outcome) {
                Some(outcome) => {
                    p.finished = Some(FinishedPick {
                        outcome,
                        reason,
                        phase_duration_ns,
                    });
                    p.holding = false;
                }
                None => self.bad_lines += 1,
            },
        }
    }

    pub fn get(&self, request_id: u64) -> Option<&JournaledPick> {
        self.picks.get(&request_id)
    }

    /// Picks accepted and not finished, oldest first.
    pub fn open_picks(&self) -> Vec<&JournaledPick> {
        self.order
            .iter()
            .filter_map(|id| self.picks.get(id))
            .filter(|p| p.finished.is_none())
            .collect()
    }

    pub fn len(&self) -> usize {
        self.order.len()
    }

    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }
}

/// The writer hwio holds.
pub struct PickJournal {
    file: File,
    path: PathBuf,
}

impl std::fmt::Debug for PickJournal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PickJournal").field("path", &self.path).finish()
    }
}

fn unix_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

fn open_append(path: &Path) -> std::io::Result<File> {
    use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        if !dir.exists() {
            std::fs::DirBuilder::new()
                .recursive(true)
                .mode(0o700)
                .create(dir)?;
        }
    }
    OpenOptions::new()
        .create(true)
        .append(true)
        .mode(0o600)
        .open(path)
}

impl PickJournal {
    /// Opens (creating owner-only) the journal for appending; compacts it first when large.
    pub fn open(path: &Path) -> std::io::Result<Self> {
        if std::fs::metadata(path).is_ok_and(|m| m.len() > COMPACT_ABOVE_BYTES) {
            compact(path)?;
        }
        Ok(Self {
            file: open_append(path)?,
            path: path.to_path_buf(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one entry (one `write`, so concurrent readers never see half of it mixed with
    /// another) and waits until it is on disk.
    pub fn append(&mut self, e: &JournalEntry) -> std::io::Result<()> {
        let mut line = serde_json::to_vec(e).map_err(std::io::Error::other)?;
        line.push(b'\n');
        self.file.write_all(&line)?;
        self.file.sync_data()
    }

    pub fn accepted(
        &mut self,
        request_id: u64,
        track_id: u64,
        target_base_mm: [f64; 3],
    ) -> std::io::Result<()> {
        self.append(&JournalEntry::Accepted {
            request_id,
            track_id,
            target_base_mm,
            unix_ms: unix_ms(),
        })
    }

    pub fn phase(&mut self, request_id: u64, phase: PickPhase) -> std::io::Result<()> {
        self.append(&JournalEntry::Phase {
            request_id,
            phase: phase_word(phase).into(),
        })
    }

    pub fn jaws(&mut self, request_id: u64, holding: bool) -> std::io::Result<()> {
        self.append(&JournalEntry::Jaws { request_id, holding })
    }

    pub fn finished(
        &mut self,
        request_id: u64,
        outcome: PickOutcome,
        reason: &str,
        phase_duration_ns: [u64; PICK_PHASES_TIMED],
    ) -> std::io::Result<()> {
        self.append(&JournalEntry::Finished {
            request_id,
            outcome: outcome_word(outcome).into(),
            reason: reason.into(),
            phase_duration_ns,
            unix_ms: unix_ms(),
        })
    }
}

/// Rewrites the journal with the open picks and the latest finished ones (atomically: a new
/// file renamed over the old one).
fn compact(path: &Path) -> std::io::Result<()> {
    let text = std::fs::read(path)?;
    let view = JournalView::parse(&text);
    let finished: Vec<u64> = view
        .order
        .iter()
        .copied()
        .filter(|id| view.picks.get(id).is_some_and(|p| p.finished.is_some()))
        .collect();
    let drop_before = finished.len().saturating_sub(KEEP_FINISHED);
    let dropped: std::collections::HashSet<u64> = finished[..drop_before].iter().copied().collect();
    let mut kept = Vec::with_capacity(text.len() / 2);
    for line in text.split(|b| *b == b'\n') {
        if let Ok(e) = serde_json::from_slice::<JournalEntry>(line) {
            if !dropped.contains(&e.request_id()) {
                kept.extend_from_slice(line);
                kept.push(b'\n');
            }
        }
    }
    let tmp = path.with_extension("compacting");
    {
        use std::os::unix::fs::OpenOptionsExt;
        let mut f = OpenOptions::new()
            .create(true)
            .write(true)
            .truncate(true)
            .mode(0o600)
            .open(&tmp)?;
        f.write_all(&kept)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        File::open(dir)?.sync_all()?;
    }
    log::info!(
        "pick journal {}: compacted, {} finished pick(s) dropped",
        path.display(),
        dropped.len()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir() -> PathBuf {
        let d = std::env::temp_dir().join(format!(
            "pepper-journal-{}-{:?}",
            std::process::id(),
            std::thread::current().id()
        ));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_pick_is_read_back_with_its_phases_jaws_and_end() {
        let d = dir();
        let path = d.join("j.jsonl");
        let mut j = PickJournal::open(&path).unwrap();
        j.accepted(7, 70, [1.0, 2.0, 3.0]).unwrap();
        j.phase(7, PickPhase::MoveToApproach).unwrap();
        j.phase(7, PickPhase::CutAndGrip).unwrap();
        j.jaws(7, true).unwrap();
        j.accepted(8, 80, [4.0, 5.0, 6.0]).unwrap();
        let v = JournalView::read(&path).unwrap();
        let open: Vec<u64> = v.open_picks().iter().map(|p| p.request_id).collect();
        assert_eq!(open, vec![7, 8]);
        let p = v.get(7).unwrap();
        assert_eq!(p.last_phase, Some(PickPhase::CutAndGrip));
        assert!(p.holding && p.gripped && !p.released);
        j.phase(7, PickPhase::Release).unwrap();
        j.jaws(7, false).unwrap();
        j.finished(7, PickOutcome::Success, "in the basket", [5; PICK_PHASES_TIMED])
            .unwrap();
        let v = JournalView::read(&path).unwrap();
        let p = v.get(7).unwrap();
        assert!(p.released && !p.holding);
        let f = p.finished.as_ref().unwrap();
        assert_eq!(
            (f.outcome, f.reason.as_str()),
            (PickOutcome::Success, "in the basket")
        );
        assert_eq!(v.open_picks().len(), 1);
        assert_eq!(v.bad_lines, 0);
        use std::os::unix::fs::PermissionsExt;
        assert_eq!(
            std::fs::metadata(&path).unwrap().permissions().mode() & 0o777,
            0o600
        );
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_torn_last_line_is_ignored_and_garbage_counted() {
        let mut text = Vec::new();
        for e in [
            JournalEntry::Accepted {
                request_id: 1,
                track_id: 2,
                target_base_mm: [0.0; 3],
                unix_ms: 0,
            },
            JournalEntry::Phase {
                request_id: 1,
                phase: "advance".into(),
            },
        ] {
            text.extend(serde_json::to_vec(&e).unwrap());
            text.push(b'\n');
        }
        text.extend(b"not json\n{\"event\":\"phase\",\"request_id\":99,\"phase\":\"advance\"}\n");
        text.extend(b"{\"event\":\"finished\",\"request_id\":1,\"outc");
        let v = JournalView::parse(&text);
        assert_eq!(
            v.bad_lines, 2,
            "garbage and an orphan; the torn tail is not counted"
        );
        let p = v.get(1).unwrap();
        assert_eq!(p.last_phase, Some(PickPhase::Advance));
        assert!(p.finished.is_none(), "the torn end does not count");
        assert_eq!(JournalView::parse(b"").len(), 0);
        assert_eq!(JournalView::parse(b"{\"event\":").len(), 0);
    }

    #[test]
    fn compaction_keeps_open_picks_and_the_latest_finished() {
        let d = dir();
        let path = d.join("j.jsonl");
        let mut j = PickJournal::open(&path).unwrap();
        j.accepted(1, 1, [0.0; 3]).unwrap();
        for id in 2..(KEEP_FINISHED as u64 + 12) {
            j.accepted(id, id, [0.0; 3]).unwrap();
            j.finished(id, PickOutcome::Failed, "x", [0; PICK_PHASES_TIMED])
                .unwrap();
        }
        drop(j);
        compact(&path).unwrap();
        let v = JournalView::read(&path).unwrap();
        assert_eq!(v.len(), KEEP_FINISHED + 1);
        assert_eq!(v.open_picks()[0].request_id, 1);
        assert!(v.get(2).is_none() && v.get(KEEP_FINISHED as u64 + 11).is_some());
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn names_round_trip() {
        for o in [
            PickOutcome::Success,
            PickOutcome::Failed,
            PickOutcome::Aborted,
            PickOutcome::Refused,
        ] {
            assert_eq!(parse_outcome(outcome_word(o)), Some(o));
        }
        for p in (0..16).filter_map(PickPhase::from_u32) {
            assert_eq!(parse_phase(phase_word(p)), Some(p));
        }
        assert_eq!(parse_phase("nonsense"), None);
    }
}
