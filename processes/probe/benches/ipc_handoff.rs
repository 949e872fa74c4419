//! Frame hand-off between two processes: iceoryx2 zero-copy against a Unix domain socket, for a
//! 1280x720 RGB + Z16 frame (4.6 MB) and a 64-byte message, printed side by side with ratios.
//!
//! `cargo bench -p pepper-probe --bench ipc_handoff`. The receiver is this same binary started
//! as a child process; it busy-polls and stamps CLOCK_MONOTONIC on receipt, the sender stamps
//! just before sending, so each figure is one send-to-receive latency across processes.

use hdrhistogram::Histogram;
use pepper_shared_types::ipc::{create_named_node, FramePublisher, FrameSubscriber};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::DEFAULT_FRAME_PAYLOAD_BYTES;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::{Command, Stdio};
use std::time::Duration;

const ROLE_ENV: &str = "PEPPER_BENCH_ROLE";
const SAMPLES: usize = 600;
const WARMUP: usize = 50;
/// A camera sends at 30 Hz; a faster rate shows the same latency and keeps the bench short.
const SEND_PERIOD: Duration = Duration::from_millis(4);

fn main() {
    pepper_shared_types::ipc::init_logging();
    if let Ok(role) = std::env::var(ROLE_ENV) {
        child(&role);
        return;
    }
    // `cargo bench` passes `--bench`; other arguments (filters) are ignored.
    let mut rows = Vec::new();
    for (name, kind, len) in [
        ("iceoryx2 4.6 MB", "iox", DEFAULT_FRAME_PAYLOAD_BYTES),
        ("iceoryx2 64 B", "iox", 64),
        ("unix socket 4.6 MB", "uds", DEFAULT_FRAME_PAYLOAD_BYTES),
        ("unix socket 64 B", "uds", 64),
    ] {
        eprintln!("measuring {name} ({SAMPLES} samples)...");
        let h = measure(kind, len);
        rows.push((name, h));
    }
    println!("\nFrame hand-off latency between two processes (send -> receive), microseconds");
    println!("{:<22} {:>10} {:>10} {:>10}", "transport", "p50", "p99", "max");
    for (name, h) in &rows {
        println!(
            "{:<22} {:>10.1} {:>10.1} {:>10.1}",
            name,
            q(h, 0.5),
            q(h, 0.99),
            h.max() as f64 / 1000.0
        );
    }
    let (iox_big, iox_small, uds_big) = (&rows[0].1, &rows[1].1, &rows[2].1);
    println!(
        "\niceoryx2 4.6 MB / iceoryx2 64 B:       p50 {:.2}x  p99 {:.2}x   (target: within 2x)",
        q(iox_big, 0.5) / q(iox_small, 0.5),
        q(iox_big, 0.99) / q(iox_small, 0.99)
    );
    println!(
        "unix socket 4.6 MB / iceoryx2 4.6 MB:  p50 {:.1}x  p99 {:.1}x   (target: at least 100x)",
        q(uds_big, 0.5) / q(iox_big, 0.5),
        q(uds_big, 0.99) / q(iox_big, 0.99)
    );
}

fn q(h: &Histogram<u64>, quantile: f64) -> f64 {
    h.value_at_quantile(quantile) as f64 / 1000.0
}

fn spawn_child(role: &str, arg: &str) -> std::process::Child {
    Command::new(std::env::current_exe().expect("bench executable"))
        .env(ROLE_ENV, role)
        .arg(arg)
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn receiver")
}

fn measure(kind: &str, len: usize) -> Histogram<u64> {
    let tag = format!("bench{}x{}", std::process::id(), len);
    let mut child;
    let mut out;
    match kind {
        "iox" => {
            let node = create_named_node("bench-sender").expect("node");
            let publisher = FramePublisher::new(&node, &tag, len).expect("publisher");
            child = spawn_child(&format!("iox:{len}"), &tag);
            out = BufReader::new(child.stdout.take().expect("stdout"));
            wait_ready(&mut out);
            for _ in 0..SAMPLES + WARMUP {
                let mut loan = publisher.loan().expect("loan");
                loan.header_mut().sequence = 1;
                loan.header_mut().capture_time_ns = monotonic_ns();
                loan.send().expect("send"); // stamps publish_time_ns immediately before send
                std::thread::sleep(SEND_PERIOD);
            }
            read_histogram(out, &mut child)
        }
        _ => {
            let path = std::env::temp_dir().join(format!("{tag}.sock"));
            let _ = std::fs::remove_file(&path);
            let listener = UnixListener::bind(&path).expect("bind");
            child = spawn_child(&format!("uds:{len}"), &path.display().to_string());
            let (mut stream, _) = listener.accept().expect("accept");
            out = BufReader::new(child.stdout.take().expect("stdout"));
            wait_ready(&mut out);
            let mut buf = vec![0x5au8; 8 + len];
            for _ in 0..SAMPLES + WARMUP {
                buf[..8].copy_from_slice(&monotonic_ns().to_le_bytes());
                stream.write_all(&buf).expect("write");
                std::thread::sleep(SEND_PERIOD);
            }
            let h = read_histogram(out, &mut child);
            let _ = std::fs::remove_file(&path);
            h
        }
    }
}

fn wait_ready(out: &mut impl BufRead) {
    let mut line = String::new();
    out.read_line(&mut line).expect("ready line");
    assert_eq!(line.trim(), "ready", "receiver did not start");
}

fn read_histogram(mut out: impl BufRead, child: &mut std::process::Child) -> Histogram<u64> {
    let mut h = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).expect("histogram");
    let mut line = String::new();
    while out.read_line(&mut line).expect("read") > 0 {
        if let Ok(ns) = line.trim().parse::<u64>() {
            h.record(ns.max(1)).expect("record");
        }
        line.clear();
    }
    child.wait().expect("receiver exit");
    h
}

/// The receiving process: prints "ready", then one latency in ns per received message after
/// the warm-up.
fn child(role: &str) {
    let arg = std::env::args().nth(1).expect("argument");
    let (kind, len) = role.split_once(':').expect("role");
    let len: usize = len.parse().expect("len");
    let mut lat = Vec::with_capacity(SAMPLES);
    let stdout = std::io::stdout();
    match kind {
        "iox" => {
            let node = create_named_node("bench-receiver").expect("node");
            let sub = FrameSubscriber::new(&node, &arg).expect("subscriber");
            println!("ready");
            let _ = stdout.lock().flush();
            let mut n = 0;
            while n < SAMPLES + WARMUP {
                if let Some(s) = sub.receive().expect("receive") {
                    let now = monotonic_ns();
                    assert_eq!(s.payload().len(), len);
                    if n >= WARMUP {
                        lat.push(now.saturating_sub(s.user_header().publish_time_ns));
                    }
                    n += 1;
                } else {
                    std::hint::spin_loop();
                }
            }
        }
        _ => {
            let mut stream = UnixStream::connect(&arg).expect("connect");
            println!("ready");
            let _ = stdout.lock().flush();
            let mut buf = vec![0u8; 8 + len];
            for n in 0..SAMPLES + WARMUP {
                stream.read_exact(&mut buf).expect("read");
                let now = monotonic_ns();
                let sent = u64::from_le_bytes(buf[..8].try_into().expect("8 bytes"));
                if n >= WARMUP {
                    lat.push(now.saturating_sub(sent));
                }
            }
        }
    }
    let mut o = stdout.lock();
    for l in lat {
        let _ = writeln!(o, "{l}");
    }
}
