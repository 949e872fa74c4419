//! The 433-byte state stream: one fed client at a time, frames at the controller's rate, and
//! the injected stream faults.

use super::*;

pub(super) fn stream_accept(l: TcpListener, sh: Arc<Shared>) {
    let busy = Arc::new(AtomicBool::new(false));
    let mut ignored: Vec<TcpStream> = Vec::new();
    let mut ignored_gen = sh.generation.load(Ordering::SeqCst);
    let mut handlers: Vec<JoinHandle<()>> = Vec::new();
    while !sh.stop.load(Ordering::SeqCst) {
        match l.accept() {
            Ok((conn, _)) => {
                if busy.load(Ordering::SeqCst) || sh.lock().powered_off {
                    // One client only: accepted at TCP level, never fed (as the controller).
                    ignored.push(conn);
                    continue;
                }
                busy.store(true, Ordering::SeqCst);
                let (sh2, busy2) = (sh.clone(), busy.clone());
                if let Ok(h) = std::thread::Builder::new()
                    .name("fr5emu-push".into())
                    .spawn(move || {
                        push_frames(conn, &sh2);
                        busy2.store(false, Ordering::SeqCst);
                    })
                {
                    handlers.push(h);
                } else {
                    busy.store(false, Ordering::SeqCst);
                }
                handlers.retain(|h| !h.is_finished());
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(5));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
        // Ignored sockets close with a connection drop, like the others.
        let g = sh.generation.load(Ordering::SeqCst);
        if g != ignored_gen {
            ignored.clear();
            ignored_gen = g;
        }
    }
    for h in handlers {
        let _ = h.join();
    }
}

pub(super) fn push_frames(mut conn: TcpStream, sh: &Shared) {
    let gen = sh.generation.load(Ordering::SeqCst);
    let period = Duration::from_secs_f64(1.0 / sh.cfg.stream_hz.clamp(1.0, 1000.0));
    let _ = conn.set_write_timeout(Some(Duration::from_millis(500)));
    let _ = conn.set_nodelay(true);
    let mut next = Instant::now();
    loop {
        if sh.stop.load(Ordering::SeqCst) || sh.generation.load(Ordering::SeqCst) != gen {
            let _ = conn.shutdown(std::net::Shutdown::Both);
            return;
        }
        let frame = {
            let mut s = sh.lock();
            if s.powered_off {
                return;
            }
            if s.stream_frozen {
                None
            } else {
                let corrupt = s.corrupt_frames > 0;
                if corrupt {
                    s.corrupt_frames -= 1;
                }
                let f = StateFrame {
                    counter: s.frame_counter,
                    program_state: if s.motion.is_some() { 2 } else { 1 },
                    joints_deg: s.joints,
                    tcp_pose: sh.cfg.tool.tcp_pose(&s.joints),
                    joint_torque_nm: [0.0; 6],
                    force_torque: [0.0; 6],
                };
                s.frame_counter = s.frame_counter.wrapping_add(1);
                Some(encode_frame(&f, corrupt))
            }
        };
        if let Some(b) = frame {
            if conn.write_all(&b).is_err() {
                return;
            }
        }
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
}
