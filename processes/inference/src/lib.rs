//! Inference stage: YOLOv8 stem detector.
