//! What crosses the network, byte for byte. Fragments and parameters keep the shared-memory
//! headers, written field by field in little-endian order followed by the f32 body; the rare
//! control messages (join, parameter requests, heartbeats) are bincode. Every decoder checks
//! lengths first, so garbage from the wire is an error, never a panic.

use goalrl_protocol::{EpisodeStats, FragmentHeader, ParamHeader};
use serde::{Deserialize, Serialize};

/// A message from the wire that does not decode.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("{what}: {reason}")]
pub struct WireError {
    pub what: &'static str,
    pub reason: String,
}

fn wire_err(what: &'static str, reason: impl Into<String>) -> WireError {
    WireError { what, reason: reason.into() }
}

/// Reads little-endian fields off the front of a byte slice.
struct Reader<'a> {
    bytes: &'a [u8],
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let (head, rest) = self.bytes.split_at(N);
        self.bytes = rest;
        head.try_into().expect("split at N")
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
}

fn put_f32s(out: &mut Vec<u8>, body: &[f32]) {
    out.reserve(body.len() * 4);
    for x in body {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

/// Decodes `bytes` (a multiple of 4) into `out`, which must have the right length.
pub fn read_f32s(bytes: &[u8], out: &mut [f32]) {
    for (o, c) in out.iter_mut().zip(bytes.chunks_exact(4)) {
        *o = f32::from_le_bytes(c.try_into().expect("chunks of 4"));
    }
}

pub const FRAGMENT_HEADER_BYTES: usize = 48;

pub fn encode_fragment(h: &FragmentHeader, body: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(FRAGMENT_HEADER_BYTES + body.len() * 4);
    for x in [h.protocol, h.kind] {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out.extend_from_slice(&h.layout_hash.to_le_bytes());
    for x in [h.actor, h.env] {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out.extend_from_slice(&h.policy_version.to_le_bytes());
    for x in [h.steps, h.len] {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out.extend_from_slice(&h.seq.to_le_bytes());
    put_f32s(&mut out, body);
    out
}

/// The header and the body's bytes (`len` f32s, checked against the header).
pub fn decode_fragment(bytes: &[u8]) -> Result<(FragmentHeader, &[u8]), WireError> {
    let w = "fragment";
    if bytes.len() < FRAGMENT_HEADER_BYTES {
        return Err(wire_err(w, format!("{} bytes, shorter than its header", bytes.len())));
    }
    let mut r = Reader { bytes };
    let h = FragmentHeader {
        protocol: r.u32(),
        kind: r.u32(),
        layout_hash: r.u64(),
        actor: r.u32(),
        env: r.u32(),
        policy_version: r.u64(),
        steps: r.u32(),
        len: r.u32(),
        seq: r.u64(),
    };
    let body = r.bytes;
    if body.len() != h.len as usize * 4 {
        return Err(wire_err(w, format!("header says {} f32s, body has {} bytes", h.len, body.len())));
    }
    Ok((h, body))
}

pub const PARAM_HEADER_BYTES: usize = 40;

/// How a group asks for its parameter snapshots (`goalrl actors --snapshot-encoding`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SnapshotEncoding {
    /// The learner's values, 4 bytes each.
    #[default]
    F32,
    /// bfloat16 (f32's sign, exponent and top 7 mantissa bits, rounded to nearest even): 2
    /// bytes each, a relative error of at most 2⁻⁸; the learner keeps training in f32.
    Bf16,
}

impl SnapshotEncoding {
    /// Bytes per parameter.
    pub fn width(self) -> usize {
        match self {
            Self::F32 => 4,
            Self::Bf16 => 2,
        }
    }

    /// The first byte of a reply carrying a snapshot in this encoding.
    pub fn reply_byte(self) -> u8 {
        match self {
            Self::F32 => params_reply::SNAPSHOT,
            Self::Bf16 => params_reply::SNAPSHOT_BF16,
        }
    }

    /// The encoding a reply's first byte announces, if it carries a snapshot.
    pub fn of_reply(byte: u8) -> Option<Self> {
        match byte {
            params_reply::SNAPSHOT => Some(Self::F32),
            params_reply::SNAPSHOT_BF16 => Some(Self::Bf16),
            _ => None,
        }
    }
}

/// f32 → bfloat16, rounded to nearest even; a NaN stays a NaN.
pub fn to_bf16(x: f32) -> u16 {
    let b = x.to_bits();
    if x.is_nan() {
        return ((b >> 16) as u16) | 0x0040;
    }
    ((b + 0x7fff + ((b >> 16) & 1)) >> 16) as u16
}

pub fn from_bf16(h: u16) -> f32 {
    f32::from_bits((h as u32) << 16)
}

pub fn encode_params(h: &ParamHeader, body: &[f32], encoding: SnapshotEncoding) -> Vec<u8> {
    let mut out = Vec::with_capacity(PARAM_HEADER_BYTES + body.len() * encoding.width());
    for x in [h.protocol, h.len] {
        out.extend_from_slice(&x.to_le_bytes());
    }
    for x in [h.layout_hash, h.version, h.consumed_reacher, h.consumed_setter] {
        out.extend_from_slice(&x.to_le_bytes());
    }
    match encoding {
        SnapshotEncoding::F32 => put_f32s(&mut out, body),
        SnapshotEncoding::Bf16 => {
            for &x in body {
                out.extend_from_slice(&to_bf16(x).to_le_bytes());
            }
        }
    }
    out
}

/// Decodes a snapshot's body (`encoding`, of the right length) into `out`.
pub fn read_params(bytes: &[u8], encoding: SnapshotEncoding, out: &mut [f32]) {
    match encoding {
        SnapshotEncoding::F32 => read_f32s(bytes, out),
        SnapshotEncoding::Bf16 => {
            for (o, c) in out.iter_mut().zip(bytes.chunks_exact(2)) {
                *o = from_bf16(u16::from_le_bytes([c[0], c[1]]));
            }
        }
    }
}

/// The header and the body's bytes (`len` parameters in `encoding`, checked against the header).
pub fn decode_params(bytes: &[u8], encoding: SnapshotEncoding) -> Result<(ParamHeader, &[u8]), WireError> {
    let w = "parameter snapshot";
    if bytes.len() < PARAM_HEADER_BYTES {
        return Err(wire_err(w, format!("{} bytes, shorter than its header", bytes.len())));
    }
    let mut r = Reader { bytes };
    let h = ParamHeader {
        protocol: r.u32(),
        len: r.u32(),
        layout_hash: r.u64(),
        version: r.u64(),
        consumed_reacher: r.u64(),
        consumed_setter: r.u64(),
    };
    if r.bytes.len() != h.len as usize * encoding.width() {
        return Err(wire_err(
            w,
            format!("header says {} parameters ({encoding:?}), body has {} bytes", h.len, r.bytes.len()),
        ));
    }
    Ok((h, r.bytes))
}

pub const STATS_BYTES: usize = 10 * 4 + 8 + 8;

pub fn encode_stats(s: &EpisodeStats) -> Vec<u8> {
    let mut out = Vec::with_capacity(STATS_BYTES);
    for x in [s.actor, s.env, s.steps, s.goals_set, s.goals_reached, s.apples, s.bombs, s.end, s.success] {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out.extend_from_slice(&s.block_shift.to_le_bytes());
    out.extend_from_slice(&s.ret.to_le_bytes());
    out.extend_from_slice(&s.policy_version.to_le_bytes());
    out
}

pub fn decode_stats(bytes: &[u8]) -> Result<EpisodeStats, WireError> {
    if bytes.len() != STATS_BYTES {
        return Err(wire_err("episode stats", format!("{} bytes, expected {STATS_BYTES}", bytes.len())));
    }
    let mut r = Reader { bytes };
    Ok(EpisodeStats {
        actor: r.u32(),
        env: r.u32(),
        steps: r.u32(),
        goals_set: r.u32(),
        goals_reached: r.u32(),
        apples: r.u32(),
        bombs: r.u32(),
        end: r.u32(),
        success: r.u32(),
        block_shift: r.f32(),
        ret: r.f64(),
        policy_version: r.u64(),
    })
}

pub fn encode_u64s(xs: &[u64]) -> Vec<u8> {
    xs.iter().flat_map(|x| x.to_le_bytes()).collect()
}

pub fn decode_u64s(bytes: &[u8]) -> Result<Vec<u64>, WireError> {
    if !bytes.len().is_multiple_of(8) {
        return Err(wire_err("acknowledgements", format!("{} bytes, not a multiple of 8", bytes.len())));
    }
    Ok(bytes.chunks_exact(8).map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes"))).collect())
}

/// An actor group asks to join the run.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct JoinRequest {
    pub protocol: u32,
    /// The group's goalrl build ([`RunSpec::build`](goalrl_protocol::RunSpec)).
    pub build: String,
    /// The run's secret, from the learner's run directory.
    pub secret: String,
    /// Who asks (host and process), for the learner's log; a group that rejoins under the same
    /// name gets its actor ids back.
    pub group: String,
    /// Actor processes in the group.
    pub actors: u32,
}

/// The learner's answer to a [`JoinRequest`].
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum JoinReply {
    Admitted {
        /// Names the group's keys; fragments under another token are dropped.
        token: String,
        /// The group's actors take ids `first_actor ..`.
        first_actor: u32,
        /// The learner's [`RunSpec`](goalrl_protocol::RunSpec), encoded.
        spec: Vec<u8>,
    },
    Refused(String),
}

/// A group asks for parameters newer than the version it has.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ParamsRequest {
    pub token: String,
    pub have: Option<u64>,
    pub encoding: SnapshotEncoding,
}

/// First byte of a parameter reply.
pub mod params_reply {
    /// Nothing newer than what the group has.
    pub const NO_NEWS: u8 = 0;
    /// A snapshot follows, f32.
    pub const SNAPSHOT: u8 = 1;
    /// The token is not (or no longer) admitted: join again.
    pub const UNKNOWN_GROUP: u8 = 2;
    /// A snapshot follows, bfloat16.
    pub const SNAPSHOT_BF16: u8 = 3;
}

/// What crossed the network between an actor group and the learner's host, counted the same
/// way at both ends: "up" is toward the learner, "down" toward the actors; bytes are payloads.
/// A group sends its own as its heartbeat.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Traffic {
    pub fragments: u64,
    /// Env steps in the πR fragments.
    pub env_steps: u64,
    pub snapshots: u64,
    pub bytes_up: u64,
    pub bytes_down: u64,
}

impl Traffic {
    /// Bytes on the wire (both ways) per env step sent.
    pub fn bytes_per_step(&self) -> f64 {
        (self.bytes_up + self.bytes_down) as f64 / self.env_steps.max(1) as f64
    }
}

pub fn encode<T: Serialize>(x: &T) -> Vec<u8> {
    bincode::serde::encode_to_vec(x, bincode::config::standard()).expect("wire messages always encode")
}

pub fn decode<T: for<'de> Deserialize<'de>>(what: &'static str, bytes: &[u8]) -> Result<T, WireError> {
    bincode::serde::decode_from_slice(bytes, bincode::config::standard().with_limit::<{ 1 << 20 }>())
        .map(|(x, _)| x)
        .map_err(|e| wire_err(what, e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fragments_round_trip_and_garbage_is_an_error() {
        let h = FragmentHeader {
            protocol: 2,
            kind: 1,
            layout_hash: 0xdead_beef_0123,
            actor: 7,
            env: 3,
            policy_version: 99,
            steps: 50,
            len: 3,
            seq: 12345,
        };
        let body = [1.5f32, -2.0, f32::MIN_POSITIVE];
        let bytes = encode_fragment(&h, &body);
        assert_eq!(bytes.len(), FRAGMENT_HEADER_BYTES + 12);
        let (h2, b) = decode_fragment(&bytes).unwrap();
        assert_eq!(h2, h);
        let mut out = [0f32; 3];
        read_f32s(b, &mut out);
        assert_eq!(out, body);
        assert!(decode_fragment(&bytes[..20]).is_err());
        assert!(decode_fragment(&bytes[..bytes.len() - 1]).is_err());
        let mut longer = bytes.clone();
        longer.extend_from_slice(&[0; 4]);
        assert!(decode_fragment(&longer).unwrap_err().reason.contains("header says 3"));
    }

    #[test]
    fn params_stats_and_acks_round_trip() {
        let h = ParamHeader {
            protocol: 2,
            len: 2,
            layout_hash: 5,
            version: 6,
            consumed_reacher: 7,
            consumed_setter: 8,
        };
        let f32s = SnapshotEncoding::F32;
        let (h2, b) =
            decode_params(&encode_params(&h, &[3.0, 4.0], f32s), f32s).map(|(h, b)| (h, b.to_vec())).unwrap();
        assert_eq!((h2, b.len()), (h, 8));
        assert!(decode_params(&[0; 39], f32s).is_err());
        let s = EpisodeStats {
            actor: 1,
            env: 2,
            steps: 3,
            goals_set: 4,
            goals_reached: 5,
            apples: 6,
            bombs: 7,
            end: 1,
            success: 1,
            block_shift: 8.5,
            ret: -1.25,
            policy_version: 9,
        };
        assert_eq!(decode_stats(&encode_stats(&s)).unwrap(), s);
        assert!(decode_stats(&[1, 2, 3]).is_err());
        assert_eq!(decode_u64s(&encode_u64s(&[1, u64::MAX])).unwrap(), vec![1, u64::MAX]);
        assert!(decode_u64s(&[0; 9]).is_err());
        let j =
            JoinRequest { protocol: 2, build: "b".into(), secret: "s".into(), group: "g".into(), actors: 2 };
        assert_eq!(decode::<JoinRequest>("join", &encode(&j)).unwrap(), j);
        assert!(decode::<JoinRequest>("join", &[0xff; 3]).is_err());
    }

    /// bfloat16 snapshots: half the bytes, each value within 2⁻⁸ of its f32 (rounded to
    /// nearest, ties to even), exact where bf16 holds it, NaN and ±inf kept; a body of the
    /// other encoding's length is an error.
    #[test]
    fn bf16_snapshots_round_to_nearest_and_halve_the_body() {
        let h = ParamHeader {
            protocol: 2,
            len: 8,
            layout_hash: 5,
            version: 6,
            consumed_reacher: 7,
            consumed_setter: 8,
        };
        let body =
            [1.0f32, -0.3, 3.0e-8, 1234.567, f32::INFINITY, -0.0, 1.0 + 1.0 / 256.0, 1.0 + 3.0 / 256.0];
        let bf = SnapshotEncoding::Bf16;
        let bytes = encode_params(&h, &body, bf);
        assert_eq!(bytes.len(), PARAM_HEADER_BYTES + 2 * body.len());
        let (h2, b) = decode_params(&bytes, bf).unwrap();
        assert_eq!(h2, h);
        let mut out = [0f32; 8];
        read_params(b, bf, &mut out);
        for (x, y) in body.iter().zip(&out) {
            if x.is_finite() {
                assert!((x - y).abs() <= x.abs() / 256.0, "{x} → {y}");
            } else {
                assert_eq!(x, y);
            }
        }
        assert_eq!(out[0], 1.0, "exact where bf16 holds it");
        assert_eq!(out[5].to_bits(), (-0.0f32).to_bits());
        // Halfway between two bf16 values: to the even one.
        assert_eq!(out[6], 1.0);
        assert_eq!(out[7], 1.0 + 4.0 / 256.0);
        assert!(from_bf16(to_bf16(f32::NAN)).is_nan());
        assert!(decode_params(&bytes, SnapshotEncoding::F32).unwrap_err().reason.contains("header says 8"));
        for e in [SnapshotEncoding::F32, bf] {
            assert_eq!(SnapshotEncoding::of_reply(e.reply_byte()), Some(e));
        }
        assert_eq!(SnapshotEncoding::of_reply(params_reply::NO_NEWS), None);
    }
}
