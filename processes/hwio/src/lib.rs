//! Hardware I/O stage: FR5 driver, STM32 link, pick cycle.
