//! Frame probe: validates frames and reports rate and hand-off latency.
