//! The operator page (docs/operator.md), as the stage `pepper-operator`: one web page with the
//! live color image (tracks drawn on it), the depth in a perceptual colour scale with its scale
//! in mm, the track table, every stage's health, statistics and their trends over the last
//! minutes, the arm's cycle phase, and the harvest log with its counts per outcome. Start /
//! pause / stop need `operator.token` and are requests to the supervisor, which decides.
//!
//! The page is the least trusted code of the robot (it faces the network), so it runs in its
//! own process, supervised and restarted like the others, and never in the supervisor.

pub mod encode;
pub mod history;
pub mod http;
pub mod relay;
pub mod render;
pub mod server;
pub mod state;
