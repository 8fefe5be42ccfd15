//! Everything of goalrl that learns, with no I/O: networks with hand-written backward passes
//! (f32, batched; nalgebra matrices as buffers, the products on [`gemm`]), the two-level agent,
//! and the A3C math.
//!
//! # Layout
//! - [`params`]: the flat parameter vector, its named [`params::Layout`] and hash.
//! - [`gemm`]: the matrix products, packed, with micro-kernels picked at run time.
//! - [`mat`], [`activation`], [`linear`], [`lstm`]: layers (forward + backward).
//! - [`gaussian`], [`categorical`]: policy heads (log-probability, entropy, gradients).
//! - [`recurrent`]: Linear + ELU → LSTM → Linear, the shape of πR's actor and critic.
//! - [`reacher`] (πR and the flat baseline; [`obs_norm`], its optional running normalisation
//!   of the observation), [`setter`] (πS), [`attention`] (the learned
//!   embedding's f_att and z = S·a), [`agent`] (all of them).
//! - [`a3c`], [`returns`], [`rmsprop`], [`rewards`]: the learning math; [`td3`] and
//!   [`replay`] and [`novelty`], the off-policy πS's (not in the thesis).
pub mod a3c;
pub mod activation;
pub mod agent;
pub mod attention;
pub mod categorical;
pub mod gaussian;
pub mod gemm;
pub mod linear;
pub mod lstm;
pub mod mat;
pub mod novelty;
pub mod obs_norm;
pub mod params;
pub mod reacher;
pub mod recurrent;
pub mod replay;
pub mod returns;
pub mod rewards;
pub mod rmsprop;
pub mod setter;
pub mod td3;
