//! πR's network shape, used for its actor and for its critic: Linear + ELU → LSTM → Linear.
//! Shapes: x is `input × TB` (time-major), h/c are `hidden × B`, y is `output × TB`.

use crate::activation::{elu_backward, elu_inplace};
use crate::linear::Linear;
use crate::lstm::{Lstm, LstmCache, StepScratch};
use crate::mat::ensure;
use crate::params::Layout;
use nalgebra::DMatrix;
use rand::Rng;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecurrentNet {
    pub input: usize,
    pub hidden: usize,
    pub output: usize,
    pub embed: Linear,
    pub lstm: Lstm,
    pub head: Linear,
}

/// What a training unroll keeps for its backward pass. Reused between calls.
#[derive(Clone, Debug, Default)]
pub struct NetCache {
    /// ELU(embed(x)): hidden × TB.
    e: DMatrix<f32>,
    lstm: LstmCache,
    /// Outputs: output × TB.
    pub y: DMatrix<f32>,
    dh: DMatrix<f32>,
    de: DMatrix<f32>,
}

/// Scratch buffers of an inference step.
#[derive(Clone, Debug, Default)]
pub struct NetScratch {
    e: DMatrix<f32>,
    lstm: StepScratch,
}

impl RecurrentNet {
    pub fn new(layout: &mut Layout, name: &str, input: usize, hidden: usize, output: usize) -> Self {
        Self {
            input,
            hidden,
            output,
            embed: Linear::new(layout, &format!("{name}.embed"), input, hidden),
            lstm: Lstm::new(layout, &format!("{name}.lstm"), hidden, hidden),
            head: Linear::new(layout, &format!("{name}.head"), hidden, output),
        }
    }

    pub fn init(&self, p: &mut [f32], rng: &mut impl Rng) {
        self.embed.init(p, rng);
        self.lstm.init(p, rng);
        self.head.init(p, rng);
    }

    /// One inference step for B samples: (h, c) advance in place, y (output × B) is written.
    pub fn step(
        &self,
        p: &[f32],
        x: &[f32],
        h: &mut [f32],
        c: &mut [f32],
        s: &mut NetScratch,
        y: &mut [f32],
    ) {
        let b = x.len() / self.input;
        ensure(&mut s.e, self.hidden, b);
        self.embed.forward(p, x, s.e.as_mut_slice());
        elu_inplace(s.e.as_mut_slice());
        self.lstm.step(p, s.e.as_slice(), h, c, &mut s.lstm);
        self.head.forward(p, h, y);
    }

    /// Training unroll of T steps of B sequences from (h0, c0); outputs in `cache.y`.
    pub fn forward(&self, p: &[f32], x: &[f32], keep: &[f32], h0: &[f32], c0: &[f32], cache: &mut NetCache) {
        let tb = x.len() / self.input;
        ensure(&mut cache.e, self.hidden, tb);
        ensure(&mut cache.y, self.output, tb);
        self.embed.forward(p, x, cache.e.as_mut_slice());
        elu_inplace(cache.e.as_mut_slice());
        self.lstm.forward(p, cache.e.as_slice(), keep, h0, c0, &mut cache.lstm);
        self.head.forward(p, cache.lstm.h.as_slice(), cache.y.as_mut_slice());
    }

    /// Backward of the unroll in `cache` given dL/dy (output × TB); accumulates into `g`.
    pub fn backward(
        &self,
        p: &[f32],
        x: &[f32],
        keep: &[f32],
        dy: &[f32],
        cache: &mut NetCache,
        g: &mut [f32],
    ) {
        let tb = x.len() / self.input;
        ensure(&mut cache.dh, self.hidden, tb);
        ensure(&mut cache.de, self.hidden, tb);
        self.head.backward(p, cache.lstm.h.as_slice(), dy, g, Some(cache.dh.as_mut_slice()));
        self.lstm.backward(
            p,
            cache.e.as_slice(),
            keep,
            cache.dh.as_slice(),
            &mut cache.lstm,
            g,
            Some(cache.de.as_mut_slice()),
        );
        elu_backward(cache.de.as_mut_slice(), cache.e.as_slice());
        self.embed.backward(p, x, cache.de.as_slice(), g, None);
    }
}
