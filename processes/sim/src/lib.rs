//! The simulated world: plants, D435i model, emulators.
pub mod emulators;
