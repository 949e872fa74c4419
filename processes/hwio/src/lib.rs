//! Hardware I/O stage: FR5 driver, STM32 link, pick cycle.

pub mod cli;
pub mod effector;
pub mod fr5;
pub mod http;
pub mod journal;
pub mod pick;
pub mod recovery;
pub mod rpc;
pub mod service;
pub mod state_stream;
pub mod xmlrpc;
