"""Runs fws.testing.FakeController (PyPI fairino-fws, Apache-2.0) for the Rust conformance tests.

Prints one JSON line with its ports, then reads scenario commands from stdin, one per line,
answering each with one JSON line; exits when stdin closes (so a test that dies takes the fake
with it). Commands:

    trip_fault MAIN SUB     latch a controller fault
    clear_fault
    corrupt N               the next N state frames carry a bad checksum
    set_joints J1 .. J6
    calls                   the recorded calls: [[name, [args...]], ...]
    command NAME            fws's record of the SDK's wire call NAME (fws.protocol.commands,
                            generated from the vendor SDK): {"wire_args": [...], "wire_types": [...]}
"""
import json
import sys

from fws.protocol.commands import COMMANDS
from fws.testing.fake_controller import FakeController


def main() -> int:
    hz = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    fc = FakeController(host="127.0.0.1", stream_hz=hz)
    fc.start()
    print(json.dumps({"rpc_port": fc.rpc_port, "stream_port": fc.stream_port}), flush=True)
    try:
        for line in sys.stdin:
            parts = line.split()
            if not parts:
                continue
            cmd, args = parts[0], parts[1:]
            try:
                if cmd == "trip_fault":
                    fc.trip_fault(int(args[0]), int(args[1]))
                    out = {"ok": True}
                elif cmd == "clear_fault":
                    fc.clear_fault()
                    out = {"ok": True}
                elif cmd == "corrupt":
                    fc.corrupt_next_frame(int(args[0]))
                    out = {"ok": True}
                elif cmd == "set_joints":
                    fc.set_joints([float(a) for a in args])
                    out = {"ok": True}
                elif cmd == "command":
                    c = COMMANDS[args[0]]
                    out = {"ok": True, "wire_args": list(c.wire_args), "wire_types": list(c.wire_types)}
                elif cmd == "calls":
                    out = {"ok": True, "calls": [[n, list(a)] for n, a in fc.calls]}
                else:
                    out = {"ok": False, "error": f"unknown command {cmd}"}
            except Exception as e:  # report, keep serving
                out = {"ok": False, "error": f"{type(e).__name__}: {e}"}
            print(json.dumps(out, default=str), flush=True)
    finally:
        fc.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
