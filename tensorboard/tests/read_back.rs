//! Event files read back by a reader written apart from the writer: TFRecord framing checked
//! with a bit-at-a-time CRC-32C, and a generic protobuf decoder (field number → values).

use goalrl_tensorboard::EventWriter;
use std::collections::BTreeMap;

/// CRC-32C one bit at a time (not the writer's table).
fn crc(data: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { (c >> 1) ^ 0x82F6_3B78 } else { c >> 1 };
        }
    }
    !c
}

fn masked(data: &[u8]) -> u32 {
    let c = crc(data);
    c.rotate_right(15).wrapping_add(0xA282_EAD8)
}

/// The records of a file, each CRC checked.
fn records(file: &[u8]) -> Vec<Vec<u8>> {
    let mut out = vec![];
    let mut at = 0;
    let u32_at = |i: usize| u32::from_le_bytes(file[i..i + 4].try_into().unwrap());
    while at < file.len() {
        let len_bytes = &file[at..at + 8];
        let len = u64::from_le_bytes(len_bytes.try_into().unwrap()) as usize;
        assert_eq!(u32_at(at + 8), masked(len_bytes), "length CRC at byte {at}");
        let data = &file[at + 12..at + 12 + len];
        assert_eq!(u32_at(at + 12 + len), masked(data), "data CRC at byte {at}");
        out.push(data.to_vec());
        at += 12 + len + 4;
    }
    assert_eq!(at, file.len(), "no trailing bytes");
    out
}

#[derive(Debug, Clone, PartialEq)]
enum Field {
    Varint(u64),
    Fixed64([u8; 8]),
    Bytes(Vec<u8>),
    Fixed32([u8; 4]),
}

fn decode(mut buf: &[u8]) -> BTreeMap<u32, Vec<Field>> {
    fn varint(buf: &mut &[u8]) -> u64 {
        let (mut v, mut shift) = (0u64, 0);
        loop {
            let b = buf[0];
            *buf = &buf[1..];
            v |= ((b & 0x7F) as u64) << shift;
            if b < 0x80 {
                return v;
            }
            shift += 7;
        }
    }
    let mut fields: BTreeMap<u32, Vec<Field>> = BTreeMap::new();
    while !buf.is_empty() {
        let k = varint(&mut buf);
        let f = match k & 7 {
            0 => Field::Varint(varint(&mut buf)),
            1 => {
                let (v, rest) = buf.split_at(8);
                buf = rest;
                Field::Fixed64(v.try_into().unwrap())
            }
            2 => {
                let n = varint(&mut buf) as usize;
                let (v, rest) = buf.split_at(n);
                buf = rest;
                Field::Bytes(v.to_vec())
            }
            5 => {
                let (v, rest) = buf.split_at(4);
                buf = rest;
                Field::Fixed32(v.try_into().unwrap())
            }
            w => panic!("wire type {w}"),
        };
        fields.entry((k >> 3) as u32).or_default().push(f);
    }
    fields
}

fn bytes(f: &BTreeMap<u32, Vec<Field>>, n: u32) -> Vec<Vec<u8>> {
    f.get(&n)
        .into_iter()
        .flatten()
        .map(|v| match v {
            Field::Bytes(b) => b.clone(),
            other => panic!("field {n}: {other:?}"),
        })
        .collect()
}

fn wall_and_step(e: &BTreeMap<u32, Vec<Field>>) -> (f64, u64) {
    let wall = match &e[&1][0] {
        Field::Fixed64(b) => f64::from_le_bytes(*b),
        other => panic!("{other:?}"),
    };
    let step = match e.get(&2).map(|v| &v[0]) {
        Some(Field::Varint(s)) => *s,
        None => 0,
        other => panic!("{other:?}"),
    };
    (wall, step)
}

#[test]
fn scalars_and_text_read_back_as_written() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = EventWriter::create(dir.path()).unwrap();
    w.scalars(
        1000.5,
        30_000,
        &[("train/return_mean", -6944.75), ("train/lag_mean", f64::NAN), ("train/x", 2.0)],
    )
    .unwrap();
    w.scalars(1001.0, 60_000, &[("train/return_mean", 1.25)]).unwrap();
    w.text(1002.0, 0, "config", "[run]\nseed = 1").unwrap();
    w.flush().unwrap();
    let name = w.path().file_name().unwrap().to_str().unwrap().to_string();
    assert!(name.starts_with("events.out.tfevents."), "{name}");
    let recs = records(&std::fs::read(w.path()).unwrap());
    assert_eq!(recs.len(), 4);

    let first = decode(&recs[0]);
    assert_eq!(bytes(&first, 3), [b"brain.Event:2".to_vec()]);

    let scalars = |r: &[u8]| -> (f64, u64, Vec<(String, f32)>) {
        let e = decode(r);
        let (wall, step) = wall_and_step(&e);
        let summary = decode(&bytes(&e, 5)[0]);
        let values = bytes(&summary, 1)
            .iter()
            .map(|v| {
                let v = decode(v);
                let tag = String::from_utf8(bytes(&v, 1)[0].clone()).unwrap();
                let x = match &v[&2][0] {
                    Field::Fixed32(b) => f32::from_le_bytes(*b),
                    other => panic!("{other:?}"),
                };
                (tag, x)
            })
            .collect();
        (wall, step, values)
    };
    let (wall, step, values) = scalars(&recs[1]);
    assert_eq!((wall, step), (1000.5, 30_000));
    // The NaN is left out, as metrics.csv leaves its cell empty.
    assert_eq!(values, [("train/return_mean".to_string(), -6944.75), ("train/x".to_string(), 2.0)]);
    assert_eq!(scalars(&recs[2]).2, [("train/return_mean".to_string(), 1.25)]);

    let e = decode(&recs[3]);
    let value = decode(&bytes(&decode(&bytes(&e, 5)[0]), 1)[0]);
    assert_eq!(bytes(&value, 1), [b"config".to_vec()]);
    let plugin = decode(&bytes(&decode(&bytes(&value, 9)[0]), 1)[0]);
    assert_eq!(bytes(&plugin, 1), [b"text".to_vec()], "the text dashboard's plugin");
    let tensor = decode(&bytes(&value, 8)[0]);
    assert_eq!(tensor[&1], [Field::Varint(7)], "DT_STRING");
    assert_eq!(bytes(&tensor, 8), [b"[run]\nseed = 1".to_vec()]);
}

#[test]
fn two_writers_of_one_directory_make_two_files() {
    let dir = tempfile::tempdir().unwrap();
    let a = EventWriter::create(dir.path()).unwrap();
    let b = EventWriter::create(&dir.path().join("eval")).unwrap();
    assert_ne!(a.path(), b.path());
    assert_eq!(records(&std::fs::read(b.path()).unwrap()).len(), 1, "the file version event, flushed");
}

#[test]
fn the_crates_reader_finds_every_record_and_names_a_corrupt_one() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = EventWriter::create(dir.path()).unwrap();
    for step in 0..5 {
        w.scalars(1.0, step, &[("a", step as f64)]).unwrap();
    }
    w.flush().unwrap();
    let mut file = std::fs::read(w.path()).unwrap();
    let ours = goalrl_tensorboard::read::records(&file).unwrap();
    assert_eq!(ours, records(&file), "the same records as the independent reader");
    // A record cut short by a writer still appending is left out, not an error.
    let cut = &file[..file.len() - 3];
    assert_eq!(goalrl_tensorboard::read::records(cut).unwrap().len(), 5);
    let n = file.len();
    file[n - 6] ^= 0x40;
    let err = goalrl_tensorboard::read::records(&file).unwrap_err();
    assert_eq!(err.what, "data");
    assert!(err.to_string().contains("does not match its CRC"), "{err}");
}
