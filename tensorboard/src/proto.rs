//! The protobuf encoding of the few messages an event file needs (field numbers from
//! TensorFlow's `event.proto`, `summary.proto`, `tensor.proto` and `types.proto`).

/// Wire types.
const VARINT: u32 = 0;
const FIXED64: u32 = 1;
const LEN: u32 = 2;
const FIXED32: u32 = 5;

/// `DataType.DT_STRING`.
const DT_STRING: u64 = 7;

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn key(out: &mut Vec<u8>, field: u32, wire: u32) {
    varint(out, ((field << 3) | wire) as u64);
}

fn bytes(out: &mut Vec<u8>, field: u32, data: &[u8]) {
    key(out, field, LEN);
    varint(out, data.len() as u64);
    out.extend_from_slice(data);
}

/// `Event { wall_time = 1; step = 2; … }` followed by one of its `what` fields.
fn event_head(wall_time: f64, step: i64) -> Vec<u8> {
    let mut e = Vec::new();
    key(&mut e, 1, FIXED64);
    e.extend_from_slice(&wall_time.to_le_bytes());
    key(&mut e, 2, VARINT);
    varint(&mut e, step as u64);
    e
}

/// The first event of a file: `file_version = 3` "brain.Event:2".
pub fn file_version_event(wall_time: f64) -> Vec<u8> {
    let mut e = event_head(wall_time, 0);
    bytes(&mut e, 3, b"brain.Event:2");
    e
}

/// `Event.summary = 5` holding `Summary { repeated Value value = 1 }`.
fn summary_event(wall_time: f64, step: i64, values: &[Vec<u8>]) -> Vec<u8> {
    let mut summary = Vec::new();
    for v in values {
        bytes(&mut summary, 1, v);
    }
    let mut e = event_head(wall_time, step);
    bytes(&mut e, 5, &summary);
    e
}

/// Scalars: `Value { tag = 1; simple_value = 2 }` each.
pub fn scalars_event(wall_time: f64, step: i64, values: &[(&str, f32)]) -> Vec<u8> {
    let values: Vec<Vec<u8>> = values
        .iter()
        .map(|(tag, x)| {
            let mut v = Vec::new();
            bytes(&mut v, 1, tag.as_bytes());
            key(&mut v, 2, FIXED32);
            v.extend_from_slice(&x.to_le_bytes());
            v
        })
        .collect();
    summary_event(wall_time, step, &values)
}

/// Text: `Value { tag = 1; metadata = 9 { plugin_data = 1 { plugin_name = 1 "text" } };
/// tensor = 8 { dtype = 1 DT_STRING; tensor_shape = 2 {}; string_val = 8 } }`.
pub fn text_event(wall_time: f64, step: i64, tag: &str, text: &str) -> Vec<u8> {
    let mut plugin = Vec::new();
    bytes(&mut plugin, 1, b"text");
    let mut metadata = Vec::new();
    bytes(&mut metadata, 1, &plugin);
    let mut tensor = Vec::new();
    key(&mut tensor, 1, VARINT);
    varint(&mut tensor, DT_STRING);
    bytes(&mut tensor, 2, &[]);
    bytes(&mut tensor, 8, text.as_bytes());
    let mut v = Vec::new();
    bytes(&mut v, 1, tag.as_bytes());
    bytes(&mut v, 9, &metadata);
    bytes(&mut v, 8, &tensor);
    summary_event(wall_time, step, &[v])
}
