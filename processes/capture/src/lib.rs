//! Capture stage: camera backends that write RGB-D frames into shared memory.
