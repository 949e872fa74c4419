//! What the inference stage takes from a model file before and after ONNX Runtime: the
//! input/output signature, ultralytics' class-name metadata, and the raw output tensor
//! decoded into the detections it publishes. (The file's protobuf itself is parsed by ONNX
//! Runtime; the property test `model_file_mutations` feeds it damaged models.)

use crate::input::Input;
use ort::value::{Shape, SymbolicDimensions, TensorElementType, ValueType};
use pepper_inference::detector::{parse_class_names, validate_signature, yolov8_anchors};
use pepper_inference::{Letterbox, OutputLayout, PostprocessParams, Postprocessor};
use pepper_shared_types::DetectionList;

fn value_type(inp: &mut Input) -> ValueType {
    let kind = inp.u8();
    let rank = usize::from(inp.u8() % 6);
    let dims: Vec<i64> = (0..rank)
        .map(|_| {
            // Mostly the sizes a YOLO export has, sometimes anything.
            let d = inp.u16();
            match d % 8 {
                0 => -1,
                1 => 1,
                2 => 3,
                3 => 32 * i64::from(d >> 8),
                4 => 4 + i64::from(d >> 12),
                5 => yolov8_anchors(u32::from(d >> 4) * 32, u32::from(d >> 4) * 32) as i64,
                6 => i64::from(inp.u32() as i32) * i64::from(inp.u32()),
                _ => i64::from(d),
            }
        })
        .collect();
    let ty = if kind.is_multiple_of(5) {
        TensorElementType::Uint8
    } else {
        TensorElementType::Float32
    };
    let tensor = ValueType::Tensor {
        ty,
        shape: Shape::new(dims.iter().copied()),
        dimension_symbols: SymbolicDimensions::empty(dims.len()),
    };
    if kind.is_multiple_of(7) {
        ValueType::Sequence(Box::new(tensor))
    } else {
        tensor
    }
}

/// A model's inputs and outputs: refused with a reason, or a layout the decoder can size.
pub fn model_signature(data: &[u8]) {
    let mut inp = Input::new(data);
    let n_in = usize::from(inp.u8() % 3);
    let n_out = usize::from(inp.u8() % 3);
    let inputs: Vec<_> = (0..n_in)
        .map(|i| (format!("in{i}"), value_type(&mut inp)))
        .collect();
    let outputs: Vec<_> = (0..n_out)
        .map(|i| (format!("out{i}"), value_type(&mut inp)))
        .collect();
    match validate_signature(&inputs, &outputs) {
        Ok((w, h, layout)) => {
            assert!(w > 0 && h > 0 && w.is_multiple_of(32) && h.is_multiple_of(32) && w <= 4096 && h <= 4096);
            assert!(layout.classes >= 1);
            assert_eq!(layout.anchors, yolov8_anchors(w, h));
            let _ = layout.len();
        }
        Err(why) => assert!(!why.is_empty()),
    }
    let _ = parse_class_names(&String::from_utf8_lossy(inp.rest()));
}

/// The raw output of any model (a wrong export, a corrupted file, NaNs from a bad runtime):
/// the detections the stage publishes always pass the consumers' own validation.
pub fn model_output(data: &[u8]) {
    let mut inp = Input::new(data);
    let classes = usize::from(inp.u8() % 4) + 1;
    let anchors = usize::from(inp.u8() % 48) + 1;
    let layout = OutputLayout { classes, anchors };
    let src_w = u32::from(inp.u16() % 2000) + 1;
    let src_h = u32::from(inp.u16() % 2000) + 1;
    let in_w = 32 * (u32::from(inp.u8() % 20) + 1);
    let in_h = 32 * (u32::from(inp.u8() % 20) + 1);
    let confidence_threshold = f32::from(inp.u8()) / 255.0;
    let nms_iou_threshold = f32::from(inp.u8()) / 255.0;
    let mut output = Vec::with_capacity(layout.len());
    for _ in 0..layout.len() {
        let raw = inp.u32();
        // Half the values plausible (pixels, scores), half any bit pattern (NaN, inf, huge).
        output.push(if raw & 1 == 0 {
            (raw >> 8) as f32 / 256.0 - 2000.0 * ((raw >> 1) & 1) as f32
        } else {
            f32::from_bits(raw)
        });
    }
    let mut post = Postprocessor::default();
    let params = PostprocessParams {
        confidence_threshold,
        nms_iou_threshold,
    };
    assert!(post.run(&output, layout, params));
    let kept = post.kept();
    assert!(
        kept.windows(2).all(|w| w[0].score >= w[1].score),
        "not sorted by score"
    );
    let Some(lb) = Letterbox::new(src_w, src_h, in_w, in_h) else {
        return;
    };
    let mut list = DetectionList::default();
    post.fill(&lb, &mut list);
    if let Err(why) = list.validate() {
        panic!(
            "inference would publish a list every consumer rejects ({why:?}): {:?}",
            list.as_slice()
        );
    }
    // A tensor of the wrong length is refused, not read out of bounds.
    assert!(!post.run(&output[..output.len() - 1], layout, params));
}
