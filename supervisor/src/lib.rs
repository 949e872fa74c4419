//! The pepper supervisor and command-line tool.
