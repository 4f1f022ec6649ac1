//! The loss's gradient with respect to the network's inputs: what a recurrent layer in front
//! of the network (`[dqn.recurrent]`) learns from.

use super::FastMlp;
use crate::network::OutputLoss;
use crate::network::kernels::{self, Epilogue, Mat, MatMut};

impl FastMlp {
    /// One optimizer step on `loss`, as [`FastMlp::train_step_with`], with the gradient of the
    /// loss with respect to `obs` `[batch, n_in]`, before the step, written into `d_inputs`:
    /// `deltas[0] W_0`, the first hidden layer's pre-activation gradients through its weights.
    ///
    /// # Panics
    /// As [`FastMlp::train_step_with`], and if the network has no hidden layer or `d_inputs`
    /// holds fewer than `batch` rows.
    pub(super) fn step_with_input_gradient<L: OutputLoss + ?Sized>(
        &mut self,
        obs: &[f32],
        batch: usize,
        loss: &L,
        d_inputs: &mut [f32],
    ) -> f32 {
        assert!(self.params.n_layers() >= 2, "an input gradient needs a hidden layer");
        let value = self.gradient_with(obs, batch, loss);
        let (n_in, n_hidden) = (self.params.sizes[0], self.params.sizes[1]);
        let delta = Mat::row_major(&self.deltas[0], batch, n_hidden);
        let w = Mat::row_major(&self.params.weights[0], n_hidden, n_in);
        kernels::gemm_nn(self.isa, delta, w, Epilogue::Store, MatMut::row_major(d_inputs, batch, n_in));
        self.step_on_gradients();
        value
    }
}
