//! All parameters of an agent live in one flat f32 vector. A [`Layout`] names every tensor in
//! it (name, shape, offset), so checkpoints are readable and two processes can check, by the
//! [`Layout::hash`], that they mean the same thing by the same vector.
//!
//! Matrices are stored column-major (nalgebra's order): a `rows × cols` weight occupies
//! `rows·cols` consecutive floats, column after column.

use rand::Rng;
use serde::{Deserialize, Serialize};

/// Where one tensor sits in the flat vector. `Copy`, so networks keep slots, not references.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Slot {
    pub offset: usize,
    pub rows: usize,
    pub cols: usize,
}

impl Slot {
    pub fn len(&self) -> usize {
        self.rows * self.cols
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn range(&self) -> std::ops::Range<usize> {
        self.offset..self.offset + self.len()
    }
}

/// One named tensor of a layout.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Entry {
    pub name: String,
    pub slot: Slot,
    /// False for values that are set, not learned (e.g. πS's scheduled variance).
    pub trainable: bool,
}

/// The named layout of a flat parameter vector.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Layout {
    pub entries: Vec<Entry>,
    pub len: usize,
}

/// Errors of checking a parameter vector against a layout.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ParamError {
    #[error("parameter vector has {got} values, the layout expects {expected}")]
    Length { got: usize, expected: usize },
    #[error("parameter layout hash {got:#018x} does not match this agent's {expected:#018x}")]
    LayoutHash { got: u64, expected: u64 },
    #[error("parameter {name} holds a non-finite value at index {index}")]
    NotFinite { name: String, index: usize },
    #[error("input {what} holds a non-finite value at index {index}")]
    InputNotFinite { what: &'static str, index: usize },
    #[error("input {what} has {got} values, expected {expected}")]
    InputShape { what: &'static str, got: usize, expected: usize },
}

impl Layout {
    /// Appends a `rows × cols` tensor and returns where it lives.
    pub fn add(&mut self, name: impl Into<String>, rows: usize, cols: usize) -> Slot {
        self.push(name.into(), rows, cols, true)
    }

    /// Appends a tensor the optimiser must not touch.
    pub fn add_fixed(&mut self, name: impl Into<String>, rows: usize, cols: usize) -> Slot {
        self.push(name.into(), rows, cols, false)
    }

    fn push(&mut self, name: String, rows: usize, cols: usize, trainable: bool) -> Slot {
        let slot = Slot { offset: self.len, rows, cols };
        self.len += slot.len();
        self.entries.push(Entry { name, slot, trainable });
        slot
    }

    /// FNV-1a over every name, shape and offset: equal hashes mean interchangeable vectors.
    pub fn hash(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for &b in bytes {
                h ^= b as u64;
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        for e in &self.entries {
            eat(e.name.as_bytes());
            eat(&[0, e.trainable as u8]);
            for n in [e.slot.offset, e.slot.rows, e.slot.cols] {
                eat(&(n as u64).to_le_bytes());
            }
        }
        h
    }

    /// Checks a vector's length and finiteness, naming the first bad tensor.
    pub fn check(&self, p: &[f32]) -> Result<(), ParamError> {
        if p.len() != self.len {
            return Err(ParamError::Length { got: p.len(), expected: self.len });
        }
        for e in &self.entries {
            if let Some(i) = p[e.slot.range()].iter().position(|v| !v.is_finite()) {
                return Err(ParamError::NotFinite { name: e.name.clone(), index: i });
            }
        }
        Ok(())
    }

    /// Marks the tensor at `slot` as one the optimiser must not touch (a target net's copy).
    pub fn set_fixed(&mut self, slot: Slot) {
        let e = self.entries.iter_mut().find(|e| e.slot == slot).expect("a slot of this layout");
        e.trainable = false;
    }

    /// Zeroes the entries the optimiser must not change (applied to gradients).
    pub fn mask_fixed(&self, g: &mut [f32]) {
        for e in self.entries.iter().filter(|e| !e.trainable) {
            g[e.slot.range()].fill(0.0);
        }
    }

    pub fn find(&self, name: &str) -> Option<&Entry> {
        self.entries.iter().find(|e| e.name == name)
    }
}

/// PyTorch's default initialisation of `nn.Linear` / `nn.LSTM`: every weight and bias
/// U(−k, k) with k = 1/√fan_in (fan_in = input size; for the LSTM, k = 1/√hidden).
pub fn init_uniform(p: &mut [f32], slot: Slot, fan_in: usize, rng: &mut impl Rng) {
    let k = 1.0 / (fan_in.max(1) as f32).sqrt();
    for v in &mut p[slot.range()] {
        *v = rng.random_range(-k..k);
    }
}

/// Checks each input's length, `(name, length, expected)`, naming the first that is wrong.
pub fn check_lengths(lengths: &[(&'static str, usize, usize)]) -> Result<(), ParamError> {
    match lengths.iter().find(|(_, got, expected)| got != expected) {
        Some(&(what, got, expected)) => Err(ParamError::InputShape { what, got, expected }),
        None => Ok(()),
    }
}

/// Checks that an input is finite, naming it.
pub fn check_finite(what: &'static str, x: &[f32]) -> Result<(), ParamError> {
    match x.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(ParamError::InputNotFinite { what, index }),
        None => Ok(()),
    }
}
