//! The operator page end to end: `pepper run` (capture + probe + the page's own stage) serves
//! the page, the live JPEG follows the shared-memory frames, and the actions are refused
//! without the token and accepted with it: the supervisor answers the page's request and
//! publishes the stop as a safety command.

use pepper_test_fixture::*;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

const TOKEN: &str = "op-test-token-0123456789";

fn config(ns: &str) -> String {
    synthetic_camera_toml(ns, 320, 240, 15)
        + &format!(
            r#"
[supervisor]
stages = ["capture", "probe", "operator"]
heartbeat_deadline_ms = 3000
[operator]
address = "127.0.0.1:0"
token = "{TOKEN}"
image_width_px = 320
image_max_hz = 10.0
"#
        )
}

/// `pepper run` of `toml`, with its page's address once every stage is healthy.
fn start(test: &str, toml: &str) -> (Spawned, String) {
    let mut run = Spawned::pepper_run(&write_config(test, toml));
    let line = run.wait_for_text("the page address", "operator page on http://");
    let addr = text_between(&line, "http://", '/').expect("address").to_string();
    // The page is no pipeline stage: the healthy line may come before its address.
    run.seen_or_wait_for("all healthy", "stages healthy");
    (run, addr)
}

struct Reply {
    status: u16,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
}

impl Reply {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
    fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| panic!("not JSON ({e}): {:?}", self.body))
    }
}

/// A one-shot HTTP/1.1 request (the page closes every connection).
fn request(addr: &str, method: &str, path: &str, auth: Option<&str>) -> Reply {
    let mut s = TcpStream::connect(addr).expect("connect to the page");
    s.set_read_timeout(Some(Duration::from_secs(30)))
        .expect("timeout");
    let auth = auth
        .map(|t| format!("Authorization: Bearer {t}\r\n"))
        .unwrap_or_default();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\n{auth}Content-Length: 0\r\n\r\n"
    )
    .expect("send");
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).expect("read reply");
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").expect("header end");
    let head = String::from_utf8_lossy(&raw[..split]).to_string();
    let mut lines = head.lines();
    let status = lines
        .next()
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|c| c.parse().ok())
        .expect("status line");
    let headers = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(n, v)| (n.trim().to_string(), v.trim().to_string()))
        .collect();
    Reply {
        status,
        headers,
        body: raw[split + 4..].to_vec(),
    }
}

/// Fetches the live image until it shows a frame newer than `after`.
fn image_after(addr: &str, path: &str, after: u64) -> (u64, Vec<u8>) {
    let deadline = Instant::now() + GENEROUS;
    loop {
        let r = request(addr, "GET", path, None);
        if r.status == 200 {
            assert_eq!(r.header("Content-Type"), Some("image/jpeg"));
            assert_eq!(&r.body[..2], &[0xff, 0xd8], "a JPEG");
            let seq: u64 = r
                .header("X-Frame-Sequence")
                .and_then(|v| v.parse().ok())
                .expect("frame sequence header");
            if seq > after {
                return (seq, r.body);
            }
        } else {
            assert_eq!(r.status, 503, "only 'no frame yet' before the first image");
        }
        assert!(
            Instant::now() < deadline,
            "{path} never showed a frame after {after}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn page_serves_live_images_and_guards_the_actions() {
    let (mut run, addr) = start("operator", &config(&unique_namespace("operator")));

    let page = request(&addr, "GET", "/", None);
    assert_eq!(page.status, 200);
    assert!(String::from_utf8_lossy(&page.body).contains("id=\"btn-stop\""));

    // The live image follows the frames: two fetches, two different frames and images.
    let (seq1, jpeg1) = image_after(&addr, "/api/frame.jpg", 0);
    let (seq2, jpeg2) = image_after(&addr, "/api/frame.jpg", seq1);
    assert!(seq2 > seq1);
    assert_ne!(jpeg1, jpeg2, "a newer frame gives a different image");
    let (_, depth) = image_after(&addr, "/api/depth.jpg", 0);
    assert!(depth.len() > 100);

    let state = request(&addr, "GET", "/api/state", None).json();
    assert_eq!(state["operator"]["actions_enabled"], serde_json::json!(true));
    let stages: Vec<&str> = state["stages"]
        .as_array()
        .expect("stages")
        .iter()
        .filter_map(|s| s["stage"].as_str())
        .collect();
    assert_eq!(stages, vec!["capture", "probe", "operator"]);
    // The depth image's colour scale, in mm, and the stages' recent history for the sparklines.
    let range = state["depth_range_mm"].as_array().cloned().unwrap_or_default();
    assert_eq!(range.len(), 2, "depth range in the state: {state}");
    wait_until("a history of capture's rate", 500, || {
        let h = request(&addr, "GET", "/api/history", None).json();
        h["capture"]["rate_hz"].as_array().is_some_and(|a| a.len() >= 2)
    });

    // Actions: refused without or with a wrong token, nothing published.
    assert_eq!(request(&addr, "POST", "/api/action/stop", None).status, 401);
    assert_eq!(
        request(&addr, "POST", "/api/action/stop", Some("not-the-token-at-all")).status,
        403
    );
    assert_eq!(request(&addr, "GET", "/api/action/stop", Some(TOKEN)).status, 405);
    let state = request(&addr, "GET", "/api/state", None).json();
    assert_eq!(state["operator"]["mode"], "running");

    // With the token: stop is the safe state (a SafeStop safety command), start resumes.
    let r = request(&addr, "POST", "/api/action/stop", Some(TOKEN));
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["mode"], "stopped");
    run.wait_for_text("the stop published", "operator: SafeStop");
    wait_until("the state to show the stop", 200, || {
        let state = request(&addr, "GET", "/api/state", None).json();
        let cmds = state["operator"]["safety_commands"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        state["operator"]["mode"] == "stopped" && cmds.iter().any(|c| c["kind"] == "SafeStop")
    });
    let r = request(&addr, "POST", "/api/action/start", Some(TOKEN));
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["mode"], "running");

    let status = run.stop_with(nix::sys::signal::Signal::SIGTERM);
    assert!(status.success(), "pepper run exits 0 on SIGTERM: {status:?}");
    assert!(
        TcpStream::connect(&addr).is_err(),
        "the page is gone once pepper run has exited"
    );
}

/// The p50 and p99 (us) of a probe report line `... hand-off p50 X us p99 Y us ...`.
fn handoff_us(line: &str) -> Option<(f64, f64)> {
    let w: Vec<&str> = line.split_whitespace().collect();
    let p50 = w.iter().position(|x| *x == "p50")?;
    let p99 = w.iter().position(|x| *x == "p99")?;
    Some((w.get(p50 + 1)?.parse().ok()?, w.get(p99 + 1)?.parse().ok()?))
}

fn median(v: &[f64]) -> f64 {
    pepper_shared_types::stats::percentile(v, 50.0).unwrap_or(f64::NAN)
}

/// Figures for docs/operator.md, not a pass/fail test (`cargo test -p pepper-integration-tests
/// --test operator -- --ignored --nocapture`): the probe's frame hand-off latency at 1280x720 in
/// alternating phases without and with a viewer polling both images at 5 Hz and the state at
/// 2 Hz, in one run so that the machine's load is the same for both.
#[test]
#[ignore]
fn handoff_latency_with_and_without_a_viewer() {
    let ns = unique_namespace("oplat");
    let toml = config(&ns)
        .replace(
            "width = 320\nheight = 240\nfps = 15",
            "width = 1280\nheight = 720\nfps = 30",
        )
        .replace("image_width_px = 320\nimage_max_hz = 10.0", "");
    let (mut run, addr) = start("oplat", &toml);
    let phase = Duration::from_secs(10);
    let (mut off50, mut off99, mut on50, mut on99) = (vec![], vec![], vec![], vec![]);
    let mut images = 0u64;
    for round in 0..3 {
        for viewer in [false, true] {
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let poller = viewer.then(|| {
                let (stop, addr) = (stop.clone(), addr.clone());
                std::thread::spawn(move || {
                    let mut n = 0u64;
                    let mut i = 0u64;
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        for p in ["/api/frame.jpg", "/api/depth.jpg"] {
                            if request(&addr, "GET", p, None).status == 200 {
                                n += 1;
                            }
                        }
                        if i.is_multiple_of(2) {
                            let _ = request(&addr, "GET", "/api/state", None);
                        }
                        i += 1;
                        std::thread::sleep(Duration::from_millis(200));
                    }
                    n
                })
            });
            // Skip the first report of a phase (it spans the switch).
            let _ = run.wait_for("a probe report", GENEROUS, |l| l.contains("hand-off p50"));
            let end = Instant::now() + phase;
            while Instant::now() < end {
                let l = run.wait_for("a probe report", GENEROUS, |l| l.contains("hand-off p50"));
                if let Some((p50, p99)) = handoff_us(&l) {
                    let (a, b) = if viewer {
                        (&mut on50, &mut on99)
                    } else {
                        (&mut off50, &mut off99)
                    };
                    a.push(p50);
                    b.push(p99);
                }
            }
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            if let Some(p) = poller {
                images += p.join().unwrap_or(0);
            }
            eprintln!("round {round} viewer {viewer}: done");
        }
    }
    let state = request(&addr, "GET", "/api/state", None).json();
    println!(
        "FIGURES probe hand-off 1280x720: without viewer p50 median {:.0} us, p99 median {:.0} us ({} reports); \
         with viewer p50 median {:.0} us, p99 median {:.0} us ({} reports); {images} images served, \
         last encode {:.1} ms",
        median(&off50),
        median(&off99),
        off50.len(),
        median(&on50),
        median(&on99),
        on50.len(),
        state["operator"]["encode_ms_last"].as_f64().unwrap_or(f64::NAN)
    );
    assert!(run.stop_with(nix::sys::signal::Signal::SIGTERM).success());
}
