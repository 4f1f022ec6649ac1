//! The recurrent layer of `[dqn.recurrent]`: a GRU cell, PyTorch's `nn.GRUCell`, read the
//! same way (`r`, `z`, `n` gate rows; Cho et al. 2014):
//!
//! ```text
//! r  = σ(W_ir x + b_ir + W_hr h + b_hr)
//! z  = σ(W_iz x + b_iz + W_hz h + b_hz)
//! n  = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn))
//! h' = (1 - z) ⊙ n + z ⊙ h
//! ```
//!
//! [`GruParams`] holds the parameters (`weight_ih` `[3 units, n_in]`, `weight_hh` `[3 units,
//! units]`, `bias_ih`, `bias_hh` `[3 units]`), [`GruState`] steps one robot's state as it acts,
//! and [`GruUnroll`] runs a batch of sequences forward and backpropagates through time, with
//! every buffer allocated once.

use rand::Rng;

use super::kernels::{self, Epilogue, Isa, Mat, MatMut};
use super::optim::{AdamStep, RmsPropStep};
use super::{OptimizerConfig, OptimizerKind};
use crate::tensors::{Persist, TensorError, TensorReader, TensorWriter};

/// The parameters of a GRU cell in PyTorch's layout.
#[derive(Clone, Debug, PartialEq)]
pub struct GruParams {
    n_in: usize,
    units: usize,
    /// `[3 units, n_in]`: the `r`, `z` and `n` rows, in that order.
    pub(crate) weight_ih: Vec<f32>,
    /// `[3 units, units]`.
    pub(crate) weight_hh: Vec<f32>,
    /// `[3 units]`.
    pub(crate) bias_ih: Vec<f32>,
    /// `[3 units]`.
    pub(crate) bias_hh: Vec<f32>,
}

/// The names of a GRU's tensors after a prefix, in the order [`GruParams::tensors`] gives them.
pub const GRU_TENSORS: [&str; 4] = ["weight_ih", "weight_hh", "bias_ih", "bias_hh"];

impl GruParams {
    /// PyTorch's initialization: every parameter uniform in `±1 / sqrt(units)`, drawn in the
    /// order of [`GRU_TENSORS`].
    ///
    /// # Panics
    /// If `n_in` or `units` is 0.
    pub fn new_random(n_in: usize, units: usize, rng: &mut impl Rng) -> GruParams {
        let mut params = GruParams::zeros(n_in, units);
        let bound = 1.0 / (units as f32).sqrt();
        for tensor in params.tensors_mut() {
            tensor.iter_mut().for_each(|w| *w = rng.random_range(-bound..bound));
        }
        params
    }

    /// All-zero parameters.
    ///
    /// # Panics
    /// If `n_in` or `units` is 0.
    pub fn zeros(n_in: usize, units: usize) -> GruParams {
        assert!(n_in > 0 && units > 0, "a GRU of {n_in} inputs and {units} units");
        GruParams {
            n_in,
            units,
            weight_ih: vec![0.0; 3 * units * n_in],
            weight_hh: vec![0.0; 3 * units * units],
            bias_ih: vec![0.0; 3 * units],
            bias_hh: vec![0.0; 3 * units],
        }
    }

    /// Parameters from their tensors, checked against the shapes, e.g. `weight_hh holds 10
    /// values, [96, 32] needs 3,072`.
    pub fn new(n_in: usize, units: usize, tensors: [Vec<f32>; 4]) -> Result<GruParams, String> {
        if n_in == 0 || units == 0 {
            return Err(format!("a GRU of {n_in} inputs and {units} units"));
        }
        let [weight_ih, weight_hh, bias_ih, bias_hh] = tensors;
        let params = GruParams { n_in, units, weight_ih, weight_hh, bias_ih, bias_hh };
        for ((name, shape), values) in GRU_TENSORS.iter().zip(params.shapes()).zip(params.tensors()) {
            let needed: usize = shape.iter().product();
            if values.len() != needed {
                return Err(format!("{name} holds {} values, {shape:?} needs {needed}", values.len()));
            }
        }
        Ok(params)
    }

    /// Values each input has (the observation's).
    pub fn n_inputs(&self) -> usize {
        self.n_in
    }

    /// Units of the state.
    pub fn units(&self) -> usize {
        self.units
    }

    /// Scalar parameters.
    pub fn n_parameters(&self) -> usize {
        3 * self.units * (self.n_in + self.units + 2)
    }

    /// Whether `other` has the same inputs and units.
    pub fn same_shape(&self, other: &GruParams) -> bool {
        (self.n_in, self.units) == (other.n_in, other.units)
    }

    /// The tensors' shapes, in the order of [`GRU_TENSORS`].
    pub fn shapes(&self) -> [Vec<usize>; 4] {
        let gates = 3 * self.units;
        [vec![gates, self.n_in], vec![gates, self.units], vec![gates], vec![gates]]
    }

    /// The tensors, in the order of [`GRU_TENSORS`].
    pub fn tensors(&self) -> [&[f32]; 4] {
        [&self.weight_ih, &self.weight_hh, &self.bias_ih, &self.bias_hh]
    }

    /// The tensors, mutable, in the order of [`GRU_TENSORS`].
    pub fn tensors_mut(&mut self) -> [&mut [f32]; 4] {
        [&mut self.weight_ih, &mut self.weight_hh, &mut self.bias_ih, &mut self.bias_hh]
    }

    /// `self = tau * other + (1 - tau) * self` (a target network's sync).
    pub fn blend_from(&mut self, other: &GruParams, tau: f32) {
        assert!(self.same_shape(other), "blend a GRU from one of another shape");
        for (dst, src) in self.tensors_mut().into_iter().zip(other.tensors()) {
            if tau == 1.0 {
                dst.copy_from_slice(src);
            } else {
                dst.iter_mut().zip(src).for_each(|(d, s)| *d = tau * s + (1.0 - tau) * *d);
            }
        }
    }
}

impl Persist for GruParams {
    /// `(n_in, units)`.
    type Shape = (usize, usize);

    fn save<'a>(&'a self, prefix: &str, out: &mut TensorWriter<'a>) {
        for ((name, shape), values) in GRU_TENSORS.iter().zip(self.shapes()).zip(self.tensors()) {
            out.f32(format!("{prefix}{name}"), shape, values);
        }
    }

    fn load(prefix: &str, file: &TensorReader<'_>, &(n_in, units): &(usize, usize)) -> Result<GruParams, TensorError> {
        let shapes = GruParams::zeros(n_in.max(1), units.max(1)).shapes();
        let mut tensors: [Vec<f32>; 4] = Default::default();
        for ((tensor, name), shape) in tensors.iter_mut().zip(GRU_TENSORS).zip(&shapes) {
            *tensor = file.f32(&format!("{prefix}{name}"), shape)?;
        }
        GruParams::new(n_in, units, tensors).map_err(TensorError::Invalid)
    }
}

/// `tanh` as a rational function of degree 13 over 6 on `[-7.9053, 7.9053]` (clamped beyond,
/// where `tanh` is 1 in f32), Eigen's `ptanh_float`: within a few ulp, and plain arithmetic
/// the compiler vectorizes, where `f32::tanh` is a libm call per value (the gates' nonlinearities
/// took most of an update with it).
#[inline(always)]
fn tanh(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const ALPHA: [f32; 7] =
        [4.893_524_6e-3, 6.372_619_3e-4, 1.485_722_4e-5, 5.122_297e-8, -8.604_672e-11, 2.000_188e-13, -2.760_768_5e-16];
    const BETA: [f32; 4] = [4.893_525e-3, 2.268_434_7e-3, 1.185_347_1e-4, 1.198_258_4e-6];
    let x = x.clamp(-CLAMP, CLAMP);
    let x2 = x * x;
    let mut p = ALPHA[6];
    for &a in ALPHA[..6].iter().rev() {
        p = p * x2 + a;
    }
    let mut q = BETA[3];
    for &b in BETA[..3].iter().rev() {
        q = q * x2 + b;
    }
    x * p / q
}

/// The logistic function through [`tanh`]: `σ(x) = (1 + tanh(x / 2)) / 2`.
#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    0.5 + 0.5 * tanh(0.5 * x)
}

/// One step of `rows` rows: `gi = x W_ihᵀ + b_ih` must be in place; computes `gh` and the
/// gates (`r`, `z`, `n` per row) and writes the new state into `h`. With `w_hh_t` (`W_hhᵀ`,
/// `[units, 3 units]`) the product runs in axpy form, better for many rows.
#[allow(clippy::too_many_arguments)]
fn step_gates(
    isa: Isa,
    params: &GruParams,
    w_hh_t: Option<&[f32]>,
    rows: usize,
    gi: &[f32],
    h_prev: &[f32],
    gh: &mut [f32],
    gates: &mut [f32],
    h: &mut [f32],
) {
    let u = params.units;
    let h_prev_mat = Mat::row_major(h_prev, rows, u);
    let gh_mat = MatMut::row_major(gh, rows, 3 * u);
    match w_hh_t {
        Some(w_t) => {
            let bias = Epilogue::Bias { bias: &params.bias_hh, relu: false };
            kernels::gemm_nn(isa, h_prev_mat, Mat::row_major(w_t, u, 3 * u), bias, gh_mat);
        }
        None => kernels::gemm_nt(
            isa,
            h_prev_mat,
            Mat::row_major(&params.weight_hh, 3 * u, u),
            &params.bias_hh,
            false,
            gh_mat,
        ),
    }
    match isa {
        Isa::Portable => gate_rows(u, rows, gi, gh, h_prev, gates, h),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has AVX2 and FMA (`isa` was detected at run time).
        Isa::Avx2Fma => unsafe { gate_rows_avx2(u, rows, gi, gh, h_prev, gates, h) },
    }
}

/// The same code as [`gate_rows`] with 8 lanes; no FMA contraction happens, so the bits are
/// the portable path's.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn gate_rows_avx2(u: usize, rows: usize, gi: &[f32], gh: &[f32], h_prev: &[f32], gates: &mut [f32], h: &mut [f32]) {
    gate_rows(u, rows, gi, gh, h_prev, gates, h)
}

/// The gates and the new state of every row from `gi` and `gh`, one gate at a time over the
/// units (loops the compiler vectorizes).
#[inline(always)]
fn gate_rows(u: usize, rows: usize, gi: &[f32], gh: &[f32], h_prev: &[f32], gates: &mut [f32], h: &mut [f32]) {
    for row in 0..rows {
        let (gi, gh) = (&gi[row * 3 * u..(row + 1) * 3 * u], &gh[row * 3 * u..(row + 1) * 3 * u]);
        let (gi_r, rest) = gi.split_at(u);
        let (gi_z, gi_n) = rest.split_at(u);
        let (gh_r, rest) = gh.split_at(u);
        let (gh_z, gh_n) = rest.split_at(u);
        let (r, rest) = gates[row * 3 * u..(row + 1) * 3 * u].split_at_mut(u);
        let (z, n) = rest.split_at_mut(u);
        for ((r, &a), &b) in r.iter_mut().zip(gi_r).zip(gh_r) {
            *r = sigmoid(a + b);
        }
        for ((z, &a), &b) in z.iter_mut().zip(gi_z).zip(gh_z) {
            *z = sigmoid(a + b);
        }
        for (((n, &a), &b), &r) in n.iter_mut().zip(gi_n).zip(gh_n).zip(r.iter()) {
            *n = tanh(a + r * b);
        }
        let (h_prev, h) = (&h_prev[row * u..(row + 1) * u], &mut h[row * u..(row + 1) * u]);
        for (((h, &hp), &z), &n) in h.iter_mut().zip(h_prev).zip(z.iter()).zip(n.iter()) {
            *h = (1.0 - z) * n + z * hp;
        }
    }
}

/// One robot's GRU state as it acts: [`GruState::step`] on each observation,
/// [`GruState::reset`] when an episode starts. Never allocates after construction.
#[derive(Clone, Debug)]
pub struct GruState {
    isa: Isa,
    h: Vec<f32>,
    h_new: Vec<f32>,
    gi: Vec<f32>,
    gh: Vec<f32>,
    gates: Vec<f32>,
}

impl GruState {
    /// A zero state for a GRU of `units` units.
    pub fn new(units: usize) -> GruState {
        GruState {
            isa: Isa::detect(),
            h: vec![0.0; units],
            h_new: vec![0.0; units],
            gi: vec![0.0; 3 * units],
            gh: vec![0.0; 3 * units],
            gates: vec![0.0; 3 * units],
        }
    }

    /// Back to the zero state (an episode starts).
    pub fn reset(&mut self) {
        self.h.fill(0.0);
    }

    /// The current state.
    pub fn state(&self) -> &[f32] {
        &self.h
    }

    /// Put a state back (a resumed run).
    ///
    /// # Panics
    /// If `state` has another length than the units.
    pub fn set_state(&mut self, state: &[f32]) {
        self.h.copy_from_slice(state);
    }

    /// Advance on the input `x` (`params.n_inputs()` values) and return the new state.
    ///
    /// # Panics
    /// If `params` has other units than this state, or `x` fewer values than its inputs.
    pub fn step(&mut self, params: &GruParams, x: &[f32]) -> &[f32] {
        let (n_in, u) = (params.n_in, params.units);
        assert_eq!(u, self.h.len(), "a GRU state of {} units stepped by a GRU of {u}", self.h.len());
        let w_ih = Mat::row_major(&params.weight_ih, 3 * u, n_in);
        kernels::gemm_nt(
            self.isa,
            Mat::row_major(x, 1, n_in),
            w_ih,
            &params.bias_ih,
            false,
            MatMut::row_major(&mut self.gi, 1, 3 * u),
        );
        step_gates(self.isa, params, None, 1, &self.gi, &self.h, &mut self.gh, &mut self.gates, &mut self.h_new);
        std::mem::swap(&mut self.h, &mut self.h_new);
        &self.h
    }
}

/// A batch of `rows` sequences of `steps` inputs unrolled through a GRU, time-major (row `t *
/// rows + s` is step `t` of sequence `s`), and backpropagated through time. Every buffer is
/// allocated once.
#[derive(Clone, Debug)]
pub(crate) struct GruUnroll {
    isa: Isa,
    steps: usize,
    rows: usize,
    n_in: usize,
    units: usize,
    /// `[steps * rows, n_in]`: the inputs (the caller fills them).
    pub(crate) x: Vec<f32>,
    /// `[rows, units]`: the state before step 0 (the caller fills it).
    pub(crate) h0: Vec<f32>,
    /// `[steps * rows]`: 0 where the state is reset to zero before the step (an episode
    /// starts), else 1 (the caller fills it).
    pub(crate) carry: Vec<f32>,
    /// `[steps * rows, units]`: the state each step started from (after the reset).
    h_prev: Vec<f32>,
    /// `[steps * rows, units]`: the state after each step.
    pub(crate) h: Vec<f32>,
    /// `[steps * rows, 3 units]`.
    gi: Vec<f32>,
    gh: Vec<f32>,
    gates: Vec<f32>,
    /// `[steps * rows, units]`: the loss's gradient w.r.t. each step's state (the caller fills
    /// the steps it trains on).
    pub(crate) d_h: Vec<f32>,
    /// `[steps * rows, 3 units]`: the gradients w.r.t. `gi` and `gh`.
    d_gi: Vec<f32>,
    d_gh: Vec<f32>,
    /// `[rows, units]`.
    carry_grad: Vec<f32>,
    through_hh: Vec<f32>,
    /// `W_ihᵀ` `[n_in, 3 units]` and `W_hhᵀ` `[units, 3 units]` of the last forward.
    w_ih_t: Vec<f32>,
    w_hh_t: Vec<f32>,
    /// The gradients, shaped as the parameters.
    pub(crate) grads: GruParams,
}

impl GruUnroll {
    pub(crate) fn new(n_in: usize, units: usize, steps: usize, rows: usize) -> GruUnroll {
        let (n, u) = (steps * rows, units);
        GruUnroll {
            isa: Isa::detect(),
            steps,
            rows,
            n_in,
            units,
            x: vec![0.0; n * n_in],
            h0: vec![0.0; rows * u],
            carry: vec![1.0; n],
            h_prev: vec![0.0; n * u],
            h: vec![0.0; n * u],
            gi: vec![0.0; n * 3 * u],
            gh: vec![0.0; n * 3 * u],
            gates: vec![0.0; n * 3 * u],
            d_h: vec![0.0; n * u],
            d_gi: vec![0.0; n * 3 * u],
            d_gh: vec![0.0; n * 3 * u],
            carry_grad: vec![0.0; rows * u],
            through_hh: vec![0.0; rows * u],
            w_ih_t: vec![0.0; n_in * 3 * u],
            w_hh_t: vec![0.0; u * 3 * u],
            grads: GruParams::zeros(n_in, units),
        }
    }

    /// Run every step forward with `params` from `h0`.
    pub(crate) fn forward(&mut self, params: &GruParams) {
        assert!(params.n_in == self.n_in && params.units == self.units, "a GRU unroll of another shape");
        let (rows, u, n) = (self.rows, self.units, self.steps * self.rows);
        kernels::transpose(self.isa, &params.weight_ih, 3 * u, self.n_in, &mut self.w_ih_t);
        kernels::transpose(self.isa, &params.weight_hh, 3 * u, u, &mut self.w_hh_t);
        let w_ih_t = Mat::row_major(&self.w_ih_t, self.n_in, 3 * u);
        let x = Mat::row_major(&self.x, n, self.n_in);
        let bias = Epilogue::Bias { bias: &params.bias_ih, relu: false };
        kernels::gemm_nn(self.isa, x, w_ih_t, bias, MatMut::row_major(&mut self.gi, n, 3 * u));
        for t in 0..self.steps {
            let here = t * rows * u..(t + 1) * rows * u;
            for s in 0..rows {
                let keep = self.carry[t * rows + s];
                let dst = &mut self.h_prev[(t * rows + s) * u..(t * rows + s + 1) * u];
                let src = if t == 0 {
                    &self.h0[s * u..(s + 1) * u]
                } else {
                    &self.h[((t - 1) * rows + s) * u..((t - 1) * rows + s + 1) * u]
                };
                dst.iter_mut().zip(src).for_each(|(d, &v)| *d = keep * v);
            }
            let gates = t * rows * 3 * u..(t + 1) * rows * 3 * u;
            step_gates(
                self.isa,
                params,
                Some(&self.w_hh_t),
                rows,
                &self.gi[gates.clone()],
                &self.h_prev[here.clone()],
                &mut self.gh[gates.clone()],
                &mut self.gates[gates],
                &mut self.h[here],
            );
        }
    }

    /// The state after step `t` of every sequence, `[rows, units]`.
    #[cfg(test)]
    pub(crate) fn state_at(&self, t: usize) -> &[f32] {
        &self.h[t * self.rows * self.units..(t + 1) * self.rows * self.units]
    }

    /// Backpropagate `d_h` through steps `from..steps` into [`GruUnroll::grads`] (after a
    /// [`GruUnroll::forward`] with the same `params`); no gradient flows into the steps before
    /// `from` (the burn-in) or through a reset.
    pub(crate) fn backward(&mut self, params: &GruParams, from: usize) {
        let (rows, u) = (self.rows, self.units);
        self.carry_grad.fill(0.0);
        for t in (from..self.steps).rev() {
            for s in 0..rows {
                let i = t * rows + s;
                let (gates, gh) = (&self.gates[i * 3 * u..(i + 1) * 3 * u], &self.gh[i * 3 * u..(i + 1) * 3 * u]);
                let (d_gi, d_gh) =
                    (&mut self.d_gi[i * 3 * u..(i + 1) * 3 * u], &mut self.d_gh[i * 3 * u..(i + 1) * 3 * u]);
                let h_prev = &self.h_prev[i * u..(i + 1) * u];
                let d_h = &self.d_h[i * u..(i + 1) * u];
                let carry = &mut self.carry_grad[s * u..(s + 1) * u];
                for j in 0..u {
                    let (r, z, n) = (gates[j], gates[u + j], gates[2 * u + j]);
                    let dh = d_h[j] + carry[j];
                    let d_n = dh * (1.0 - z) * (1.0 - n * n);
                    let d_z = dh * (h_prev[j] - n) * z * (1.0 - z);
                    let d_r = d_n * gh[2 * u + j] * r * (1.0 - r);
                    d_gi[j] = d_r;
                    d_gi[u + j] = d_z;
                    d_gi[2 * u + j] = d_n;
                    d_gh[j] = d_r;
                    d_gh[u + j] = d_z;
                    d_gh[2 * u + j] = d_n * r;
                    carry[j] = dh * z; // the direct path; W_hhᵀ d_gh is added below
                }
            }
            // carry += d_gh W_hh: [rows, 3u] x [3u, u]
            let d_gh = Mat::row_major(&self.d_gh[t * rows * 3 * u..(t + 1) * rows * 3 * u], rows, 3 * u);
            let w_hh = Mat::row_major(&params.weight_hh, 3 * u, u);
            kernels::gemm_nn(self.isa, d_gh, w_hh, Epilogue::Store, MatMut::row_major(&mut self.through_hh, rows, u));
            for s in 0..rows {
                let keep = self.carry[t * rows + s];
                let carry = &mut self.carry_grad[s * u..(s + 1) * u];
                let through = &self.through_hh[s * u..(s + 1) * u];
                carry.iter_mut().zip(through).for_each(|(c, &v)| *c = keep * (*c + v));
            }
        }
        // Weight gradients over the trained steps at once: dW_ih = d_giᵀ x, dW_hh = d_ghᵀ h_prev.
        let trained = from * rows..self.steps * rows;
        let n = trained.len();
        let d_gi = Mat::row_major(&self.d_gi[trained.start * 3 * u..trained.end * 3 * u], n, 3 * u);
        let d_gh = Mat::row_major(&self.d_gh[trained.start * 3 * u..trained.end * 3 * u], n, 3 * u);
        let x = Mat::row_major(&self.x[trained.start * self.n_in..trained.end * self.n_in], n, self.n_in);
        let h_prev = Mat::row_major(&self.h_prev[trained.start * u..trained.end * u], n, u);
        let grads = &mut self.grads;
        if n == 0 {
            grads.tensors_mut().into_iter().for_each(|g| g.fill(0.0));
            return;
        }
        kernels::gemm_nn(
            self.isa,
            d_gi.t(),
            x,
            Epilogue::Store,
            MatMut::row_major(&mut grads.weight_ih, 3 * u, self.n_in),
        );
        kernels::gemm_nn(
            self.isa,
            d_gh.t(),
            h_prev,
            Epilogue::Store,
            MatMut::row_major(&mut grads.weight_hh, 3 * u, u),
        );
        column_sums(&self.d_gi[trained.start * 3 * u..trained.end * 3 * u], 3 * u, &mut grads.bias_ih);
        column_sums(&self.d_gh[trained.start * 3 * u..trained.end * 3 * u], 3 * u, &mut grads.bias_hh);
    }
}

/// `out[j] = Σ_i m[i, j]` for `m` row-major with `cols` columns.
fn column_sums(m: &[f32], cols: usize, out: &mut [f32]) {
    out.fill(0.0);
    for row in m.chunks_exact(cols) {
        out.iter_mut().zip(row).for_each(|(o, &v)| *o += v);
    }
}

/// The optimizer's moments for a GRU's parameters, stepped as the Q-network's are
/// ([`OptimizerConfig`]: Adam or RMSprop, the same constants).
#[derive(Clone, Debug, PartialEq)]
pub struct GruOptimizer {
    /// Steps taken (Adam's bias correction).
    pub step: u64,
    /// Adam's first moments (zeros for RMSprop), shaped as the parameters.
    pub moment1: GruParams,
    /// Adam's second moments or RMSprop's mean squares.
    pub moment2: GruParams,
}

impl GruOptimizer {
    /// Zero moments for `params`.
    pub fn new(params: &GruParams) -> GruOptimizer {
        let zeros = GruParams::zeros(params.n_in, params.units);
        GruOptimizer { step: 0, moment1: zeros.clone(), moment2: zeros }
    }

    /// One optimizer step of `params` on `grads`.
    pub(crate) fn apply(&mut self, opt: &OptimizerConfig, params: &mut GruParams, grads: &GruParams) {
        let tensors = params.tensors_mut().into_iter().zip(grads.tensors());
        let moments = self.moment1.tensors_mut().into_iter().zip(self.moment2.tensors_mut());
        match opt.kind {
            OptimizerKind::Adam => {
                self.step += 1;
                let step = AdamStep::new(opt, self.step);
                for ((p, g), (m, v)) in tensors.zip(moments) {
                    step.apply(p, g, m, v, true);
                }
            }
            OptimizerKind::RmsProp => {
                let step = RmsPropStep::new(opt);
                for ((p, g), (_, v)) in tensors.zip(moments) {
                    step.apply(p, g, v, true);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
