//! Formulas (6)/(7): the new shared model trained on the labels, with its learning-rate
//! schedule, early stopping and the data-parallel step of [`FusionConfig::gradient_shards`];
//! and the fit it reaches ([`measure_fit`]).

use lfrl_rl::FitReport;
use lfrl_rl::network::{FastMlp, ForwardScratch, MlpParams, OptimizerConfig, QNetwork, forward, greedy_action};
use rand::seq::SliceRandom;
use rayon::prelude::*;

use crate::config::{FusionConfig, LrSchedule};
use crate::distill_loss::{DistillLoss, Distillation};
use crate::fusion::{FusionObserver, SCORE_CHUNK};
use crate::samples::{in_pool, stream_rng};

/// RNG stream of the batch order.
const SHUFFLE_STREAM: u64 = 2;

/// Training and held-out samples: scaled inputs and labels.
#[derive(Clone, Copy)]
pub(crate) struct Dataset<'a> {
    pub(crate) train_x: &'a [f32],
    pub(crate) train_y: &'a [f32],
    pub(crate) val_x: &'a [f32],
    pub(crate) val_y: &'a [f32],
    pub(crate) n_inputs: usize,
    pub(crate) n_actions: usize,
}

/// The network that trains: one [`FastMlp`] stepping on whole batches, or the one that steps
/// and one worker per shard (whose gradients are computed on the current rayon pool).
enum Trainer {
    Single(FastMlp),
    Sharded { main: FastMlp, shards: Vec<FastMlp>, shard_rows: usize },
}

impl Trainer {
    fn new(init: MlpParams, optimizer: OptimizerConfig, batch_size: usize, shards: usize) -> Trainer {
        let n = shards;
        if n <= 1 {
            return Trainer::Single(FastMlp::new(init, optimizer, batch_size));
        }
        let shard_rows = batch_size.div_ceil(n);
        let shards = (0..n).map(|_| FastMlp::new(init.clone(), optimizer.clone(), shard_rows)).collect();
        Trainer::Sharded { main: FastMlp::new(init, optimizer, 1), shards, shard_rows }
    }

    fn network(&self) -> &FastMlp {
        match self {
            Trainer::Single(net) | Trainer::Sharded { main: net, .. } => net,
        }
    }

    fn set_learning_rate(&mut self, rate: f32) {
        match self {
            Trainer::Single(net) | Trainer::Sharded { main: net, .. } => net.set_learning_rate(rate),
        }
    }

    /// One step on `rows` rows of `x` `[rows, n_inputs]` and `y` `[rows, loss.width(n_actions)]`
    /// ([`DistillLoss::target_rows`]); the batch's mean loss before the step.
    fn step(&mut self, loss: DistillLoss, x: &[f32], y: &[f32], rows: usize) -> f32 {
        match self {
            Trainer::Single(net) => net.train_step_with(x, rows, &Distillation { loss, targets: y, rows }),
            Trainer::Sharded { main, shards, shard_rows } => {
                let (n_inputs, width) = (x.len() / rows, y.len() / rows);
                let main_ref = &*main;
                let used = rows.div_ceil(*shard_rows);
                let losses: Vec<f32> = shards[..used]
                    .par_iter_mut()
                    .zip(x.par_chunks(*shard_rows * n_inputs))
                    .zip(y.par_chunks(*shard_rows * width))
                    .map(|((shard, x), y)| {
                        shard.copy_params_from(main_ref);
                        shard.gradient_with(x, x.len() / n_inputs, &Distillation { loss, targets: y, rows })
                    })
                    .collect();
                // Summed in shard order, whatever thread computed each.
                for (s, shard) in shards[..used].iter().enumerate() {
                    main.add_gradients(shard, s > 0);
                }
                main.step_on_gradients();
                losses.iter().sum()
            }
        }
    }
}

/// The learning rate's multiplier over the epochs, and what early stopping watches.
struct Schedule<'c> {
    config: &'c FusionConfig,
    /// Steps of the warm-up (0: none).
    warmup_steps: usize,
    /// The multiplier the plateau reductions reached.
    plateau: f64,
    /// Held-out MSE an improvement must beat (by `min_improvement`), and the epoch it was met.
    reference: (f64, usize),
    /// Epochs since the last improvement or plateau reduction.
    plateau_epochs: usize,
}

/// The epochs of the warm-up: [`FusionConfig::warmup_epochs`], at most all but the last epoch.
fn warmup_epochs(config: &FusionConfig) -> usize {
    config.warmup_epochs.min(config.max_epochs.saturating_sub(1))
}

impl Schedule<'_> {
    fn new(config: &FusionConfig, steps_per_epoch: usize) -> Schedule<'_> {
        let warmup_steps = warmup_epochs(config) * steps_per_epoch;
        Schedule { config, warmup_steps, plateau: 1.0, reference: (f64::INFINITY, 0), plateau_epochs: 0 }
    }

    /// Whether the rate ever changes (the constant schedule without warm-up never sets it, so
    /// its steps are today's).
    fn varies(&self) -> bool {
        self.config.lr_schedule != LrSchedule::Constant || self.warmup_steps > 0
    }

    /// The rate of global step `step` (from 0) in `epoch` (from 1).
    fn rate(&self, epoch: usize, step: usize) -> f32 {
        let config = self.config;
        let base = f64::from(config.learning_rate);
        let warmup = if step < self.warmup_steps { (step + 1) as f64 / self.warmup_steps as f64 } else { 1.0 };
        let factor = match config.lr_schedule {
            LrSchedule::Constant => 1.0,
            LrSchedule::Cosine => {
                // Today's formula without warm-up; after it, over the epochs that remain.
                let w = warmup_epochs(config);
                let progress = epoch.saturating_sub(1 + w) as f64 / (config.max_epochs - w) as f64;
                0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
            }
            LrSchedule::Plateau => self.plateau,
        };
        // `x 1.0` is exact: without warm-up the cosine gives today's rates.
        (base * factor * warmup) as f32
    }

    /// After an epoch with held-out MSE `val_mse`: whether to stop (patience ran out).
    fn end_epoch(&mut self, epoch: usize, val_mse: f64) -> bool {
        let config = self.config;
        if val_mse < self.reference.0 * (1.0 - config.min_improvement) {
            self.reference = (val_mse, epoch);
            self.plateau_epochs = 0;
        } else {
            self.plateau_epochs += 1;
            if config.lr_schedule == LrSchedule::Plateau && self.plateau_epochs >= config.plateau_patience {
                self.plateau *= f64::from(config.plateau_factor);
                self.plateau_epochs = 0;
            }
        }
        config.patience > 0 && epoch - self.reference.1 >= config.patience
    }
}

/// Rows a distillation gains in a round of [`Growth`]: scaled inputs and labels, training and
/// held-out.
#[derive(Default)]
pub(crate) struct Grown {
    pub(crate) train_x: Vec<f32>,
    pub(crate) train_y: Vec<f32>,
    pub(crate) val_x: Vec<f32>,
    pub(crate) val_y: Vec<f32>,
}

impl Grown {
    fn extend(&mut self, more: Grown) {
        self.train_x.extend(more.train_x);
        self.train_y.extend(more.train_y);
        self.val_x.extend(more.val_x);
        self.val_y.extend(more.val_y);
    }

    fn view(&self, n_inputs: usize, n_actions: usize) -> Dataset<'_> {
        Dataset {
            train_x: &self.train_x,
            train_y: &self.train_y,
            val_x: &self.val_x,
            val_y: &self.val_y,
            n_inputs,
            n_actions,
        }
    }
}

/// Rounds that add rows to a distillation as it goes (the rollouts of
/// [`FusionConfig::rollout_steps`]): after each epoch of `after_epochs`, `grow` gets the
/// student and returns the rows to add.
pub(crate) struct Growth<'g> {
    /// The epochs (1-based, increasing) after which a round runs.
    pub(crate) after_epochs: Vec<usize>,
    /// One round: its index (from 0) and the student now.
    pub(crate) grow: &'g mut dyn FnMut(usize, &MlpParams) -> Result<Grown, crate::Error>,
}

/// What [`distill`] reached: the parameters kept, the epochs run, the epoch kept (from 1; the
/// last averaged), its held-out fit, the optimizer steps taken and the students averaged
/// ([`FusionConfig::average_epochs`]; 0: the best epoch's kept).
pub(crate) type Distilled = (MlpParams, usize, usize, FitReport, usize, usize);

/// Formulas (6)/(7): the network `init` trained by Adam on the MSE to the labels (plus the
/// policy-distillation term of [`FusionConfig::kl_weight`]), in shuffled mini-batches (split
/// into [`FusionConfig::gradient_shards`] on `pool`), the learning rate following
/// [`FusionConfig::warmup_epochs`] and [`FusionConfig::lr_schedule`]; keeps the parameters of
/// the epoch with the lowest held-out MSE (stopping early after [`FusionConfig::patience`]
/// epochs without an improvement, when > 0), or the mean of the last epochs' of
/// [`FusionConfig::average_epochs`]. Returns them, the epochs run, the best epoch and
/// its held-out fit. An epoch its observer's stop flag cut short is not measured (the best
/// whole epoch's student is kept), unless it is the first. With `growth`, the rows of each of
/// its rounds join the data after its epoch, and the best epoch is the best after the last
/// round that ran (the held-out rows are others before it).
pub(crate) fn distill(
    data: &Dataset,
    init: MlpParams,
    config: &FusionConfig,
    pool: &rayon::ThreadPool,
    observer: &mut dyn FusionObserver,
    mut growth: Option<Growth>,
) -> Result<Distilled, crate::Error> {
    let (n_inputs, n_actions) = (data.n_inputs, data.n_actions);
    // The data, copied when rounds will add to it.
    let mut owned = growth.as_ref().map(|_| Grown {
        train_x: data.train_x.to_vec(),
        train_y: data.train_y.to_vec(),
        val_x: data.val_x.to_vec(),
        val_y: data.val_y.to_vec(),
    });
    let n_train = data.train_x.len() / n_inputs;
    let batch_size = config.batch_size.min(n_train);
    let loss_kind = if config.kl_weight > 0.0 {
        DistillLoss::MseKl { weight: config.kl_weight, temperature: config.kl_temperature }
    } else {
        DistillLoss::Mse
    };
    let optimizer = OptimizerConfig { learning_rate: config.learning_rate, ..OptimizerConfig::default() };
    let mut trainer = Trainer::new(init.clone(), optimizer, batch_size, config.gradient_shards);
    let mut schedule = Schedule::new(config, epoch_rows(config, n_train).div_ceil(batch_size));
    let mut shuffle_rng = stream_rng(config.seed, SHUFFLE_STREAM);
    let mut order: Vec<u32> = (0..n_train as u32).collect();
    // The training rows' targets as the loss takes them: [n_train, width].
    let width = loss_kind.width(n_actions);
    let mut targets = loss_kind.target_rows(data.train_y, n_actions);
    let mut batch = Batch {
        x: vec![0.0f32; batch_size * n_inputs], // [batch, n_inputs]
        y: vec![0.0f32; batch_size * width],    // [batch, width]
        size: batch_size,
        loss: loss_kind,
    };
    let mut best: (f64, MlpParams, usize, Option<FitReport>) = (f64::INFINITY, init, 0usize, None);
    let (mut epochs, mut step) = (0, 0);
    let mut average = Average::default();
    let flag = observer.stop_flag();
    let stop = flag.as_deref();
    for epoch in 1..=config.max_epochs {
        epochs = epoch;
        let data = owned.as_ref().map_or_else(|| *data, |o| o.view(n_inputs, n_actions));
        order.shuffle(&mut shuffle_rng);
        // The first `epoch_rows` of a fresh permutation: a uniform choice of rows.
        let chosen = &order[..epoch_rows(config, order.len())];
        let rows = (data.train_x, &targets[..], chosen);
        let mut run = || train_epoch(&mut trainer, &schedule, (epoch, &mut step), rows, stop, &mut batch);
        // The sharded steps run on the pool, the whole epoch in one call (one hand-over to the
        // pool an epoch, not one a step); whole batches on the calling thread, as before.
        let loss_sum = if config.gradient_shards > 1 { pool.install(run) } else { run() };
        let stopped = stop.is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed));
        if stopped && best.2 > 0 {
            epochs = epoch - 1;
            break;
        }
        let fit = measure_fit_in(Some(pool), trainer.network().params(), data.val_x, data.val_y);
        let val_mse = fit.mse;
        observer.on_epoch(epoch, loss_sum / chosen.len() as f64, val_mse);
        observer.on_progress(epoch as u64);
        if val_mse < best.0 {
            best = (val_mse, trainer.network().params().clone(), epoch, Some(fit));
        }
        if epoch + config.average_epochs > config.max_epochs {
            average.add(trainer.network().params());
        }
        if schedule.end_epoch(epoch, val_mse) || observer.stop_requested() || stopped {
            break;
        }
        if let (Some(growth), Some(owned)) = (growth.as_mut(), owned.as_mut())
            && let Some(round) = growth.after_epochs.iter().position(|&e| e == epoch)
        {
            // The mean is of the students that trained on every round's rows.
            average = Average::default();
            let grown = (growth.grow)(round, trainer.network().params())?;
            targets.extend(loss_kind.target_rows(&grown.train_y, n_actions));
            owned.extend(grown);
            order = (0..(owned.train_x.len() / n_inputs) as u32).collect();
            // Held-out MSEs from here on are over more rows: only they compete.
            best.0 = f64::INFINITY;
            schedule.reference = (f64::INFINITY, epoch);
        }
    }
    let data = owned.as_ref().map_or_else(|| *data, |o| o.view(n_inputs, n_actions));
    if let Some(mean) = average.mean(&best.1) {
        let fit = measure_fit_in(Some(pool), &mean, data.val_x, data.val_y);
        return Ok((mean, epochs, epochs, fit, step, average.count));
    }
    // No epoch improved on the start (a diverged fit): the start is kept, and measured here.
    let fit = best.3.unwrap_or_else(|| measure_fit_in(Some(pool), &best.1, data.val_x, data.val_y));
    Ok((best.1, epochs, best.2, fit, step, 0))
}

/// The running sum of students' parameters for [`FusionConfig::average_epochs`], in f64, in
/// epoch order (so the mean's bits depend on the students alone).
#[derive(Default)]
struct Average {
    sum: Vec<f64>,
    count: usize,
}

impl Average {
    fn add(&mut self, params: &MlpParams) {
        let values = params.tensors().flatten();
        if self.count == 0 {
            self.sum = values.map(|&v| f64::from(v)).collect();
        } else {
            self.sum.iter_mut().zip(values).for_each(|(s, &v)| *s += f64::from(v));
        }
        self.count += 1;
    }

    /// The mean, shaped as `like`; `None` before any student.
    fn mean(&self, like: &MlpParams) -> Option<MlpParams> {
        if self.count == 0 {
            return None;
        }
        let mut mean = like.clone();
        let n = self.count as f64;
        mean.tensors_mut().flatten().zip(&self.sum).for_each(|(m, &s)| *m = (s / n) as f32);
        Some(mean)
    }
}

/// The rows an epoch over `n_train` training rows takes ([`FusionConfig::epoch_rows`]).
fn epoch_rows(config: &FusionConfig, n_train: usize) -> usize {
    if config.epoch_rows == 0 { n_train } else { config.epoch_rows.min(n_train) }
}

/// A batch's buffers and loss.
struct Batch {
    x: Vec<f32>,
    y: Vec<f32>,
    size: usize,
    loss: DistillLoss,
}

/// One epoch's steps over the training rows `order` of the scaled inputs `train_x` and their
/// `targets` (as the loss takes them), `step` counting the steps; the loss summed over the rows
/// (each batch's mean loss times its rows). A set `stop` flag ends the epoch after the current
/// step.
fn train_epoch(
    trainer: &mut Trainer,
    schedule: &Schedule,
    (epoch, step): (usize, &mut usize),
    (train_x, targets, order): (&[f32], &[f32], &[u32]),
    stop: Option<&std::sync::atomic::AtomicBool>,
    batch: &mut Batch,
) -> f64 {
    let (n_inputs, width) = (batch.x.len() / batch.size, batch.y.len() / batch.size);
    debug_assert_eq!(train_x.len() / n_inputs, targets.len() / width, "a target row per input row");
    let mut loss_sum = 0.0f64;
    let mut batches = order.chunks(batch.size).peekable();
    while let Some(indices) = batches.next() {
        if stop.is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed)) {
            break;
        }
        if schedule.varies() {
            trainer.set_learning_rate(schedule.rate(epoch, *step));
        }
        // The next batch's rows are scattered over the samples (megabytes): ask for them now,
        // so the memory reads overlap this step's arithmetic.
        if let Some(next) = batches.peek() {
            for &i in *next {
                let i = i as usize;
                prefetch(&train_x[i * n_inputs..][..n_inputs]);
                prefetch(&targets[i * width..][..width]);
            }
        }
        for (slot, &i) in indices.iter().enumerate() {
            let i = i as usize;
            batch.x[slot * n_inputs..][..n_inputs].copy_from_slice(&train_x[i * n_inputs..][..n_inputs]);
            batch.y[slot * width..][..width].copy_from_slice(&targets[i * width..][..width]);
        }
        let rows = indices.len();
        let loss = trainer.step(batch.loss, &batch.x[..rows * n_inputs], &batch.y[..rows * width], rows);
        loss_sum += f64::from(loss) * rows as f64;
        *step += 1;
    }
    loss_sum
}

/// Ask the CPU to bring the cache lines of `values` in (no effect on the results).
#[inline(always)]
fn prefetch(values: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        const LINE: usize = 64 / std::mem::size_of::<f32>();
        // SAFETY: a prefetch is a hint that reads nothing and cannot fault; SSE, which it
        // needs, is part of every x86_64 CPU.
        unsafe {
            for k in (0..values.len()).step_by(LINE) {
                _mm_prefetch::<_MM_HINT_T0>(values[k..].as_ptr().cast());
            }
            _mm_prefetch::<_MM_HINT_T0>(values[values.len() - 1..].as_ptr().cast());
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = values;
}

/// MSE, R^2 and action agreement of `params` on scaled inputs `x` `[n, n_inputs]` against
/// `labels` `[n, n_actions]`.
pub fn measure_fit(params: &MlpParams, x: &[f32], labels: &[f32]) -> FitReport {
    measure_fit_in(None, params, x, labels)
}

/// [`measure_fit`], the forward passes in chunks of [`SCORE_CHUNK`] rows on `pool` (the same
/// bits on any pool: the sums run in row order afterwards).
pub(crate) fn measure_fit_in(
    pool: Option<&rayon::ThreadPool>,
    params: &MlpParams,
    x: &[f32],
    labels: &[f32],
) -> FitReport {
    let (n_inputs, n_actions) = (params.n_inputs(), params.n_outputs());
    let n = x.len() / n_inputs;
    let mut predictions = vec![0.0f32; n * n_actions]; // [n, n_actions]
    in_pool(pool, || {
        x.par_chunks(SCORE_CHUNK * n_inputs).zip(predictions.par_chunks_mut(SCORE_CHUNK * n_actions)).for_each_init(
            || ForwardScratch::new(params.sizes(), SCORE_CHUNK),
            |scratch, (x, p)| forward(params, x, x.len() / n_inputs, scratch, p),
        )
    });
    let mut means = vec![0.0f64; n_actions];
    for row in labels.chunks_exact(n_actions) {
        for (m, &y) in means.iter_mut().zip(row) {
            *m += f64::from(y);
        }
    }
    means.iter_mut().for_each(|m| *m /= n.max(1) as f64);
    let (mut sse, mut sst, mut agree, mut regret) = (0.0f64, 0.0f64, 0usize, 0.0f64);
    for (y, p) in labels.chunks_exact(n_actions).zip(predictions.chunks_exact(n_actions)) {
        for ((&y, &p), m) in y.iter().zip(p).zip(&means) {
            sse += (f64::from(y) - f64::from(p)).powi(2);
            sst += (f64::from(y) - m).powi(2);
        }
        let (best, chosen) = (greedy_action(y), greedy_action(p));
        agree += usize::from(best == chosen);
        regret += f64::from(y[best]) - f64::from(y[chosen]);
    }
    let r2 = if sst > 0.0 {
        1.0 - sse / sst
    } else if sse == 0.0 {
        1.0
    } else {
        0.0
    };
    let per_sample = 1.0 / n.max(1) as f64;
    FitReport {
        r2,
        mse: sse / (n * n_actions).max(1) as f64,
        action_agreement: agree as f64 * per_sample,
        mean_regret: regret * per_sample,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn pool(threads: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap()
    }

    /// The shards' gradients, each the mean over the whole batch, sum to the batch's: a sharded
    /// step is the whole batch's step up to rounding.
    #[test]
    fn sharded_steps_follow_the_whole_batch_s_steps() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let init = MlpParams::new_random(&[28, 32, 32, 5], &mut rng);
        let (rows, pool) = (100, pool(2));
        let x: Vec<f32> = (0..rows * 28).map(|_| rng.random_range(-1.0..1.0)).collect();
        let y: Vec<f32> = (0..rows * 5).map(|_| rng.random_range(-2.0..2.0)).collect();
        let loss = DistillLoss::MseKl { weight: 1.0, temperature: 0.5 };
        let y = loss.target_rows(&y, 5); // [rows, 10]
        let mut single = Trainer::new(init.clone(), OptimizerConfig::default(), rows, 1);
        let mut sharded = Trainer::new(init.clone(), OptimizerConfig::default(), rows, 8);
        assert!(matches!(sharded, Trainer::Sharded { shard_rows: 13, .. }));
        for _ in 0..5 {
            let a = single.step(loss, &x, &y, rows);
            let b = pool.install(|| sharded.step(loss, &x, &y, rows));
            assert!((a - b).abs() <= 1e-5 * a.abs(), "loss {a} vs {b}");
            // A short last batch leaves shards empty.
            pool.install(|| sharded.step(loss, &x[..20 * 28], &y[..20 * 10], 20));
            single.step(loss, &x[..20 * 28], &y[..20 * 10], 20);
        }
        let (a, b) = (single.network().params(), sharded.network().params());
        let moved = a.tensors().flatten().zip(init.tensors().flatten()).any(|(a, b)| a != b);
        assert!(moved, "the steps changed the parameters");
        for (a, b) in a.tensors().flatten().zip(b.tensors().flatten()) {
            assert!((a - b).abs() <= 1e-4 * a.abs().max(1e-2), "{a} vs {b}");
        }
    }

    #[test]
    fn warm_up_ramps_the_rate_then_the_cosine_falls_from_it() {
        let config = FusionConfig {
            learning_rate: 0.01,
            warmup_epochs: 2,
            max_epochs: 12,
            lr_schedule: LrSchedule::Cosine,
            ..FusionConfig::default()
        };
        let schedule = Schedule::new(&config, 5);
        assert!(schedule.varies());
        assert_eq!(schedule.warmup_steps, 10);
        assert!((schedule.rate(1, 0) - 0.001).abs() < 1e-9, "{}", schedule.rate(1, 0));
        assert!((schedule.rate(2, 9) - 0.01).abs() < 1e-9);
        assert_eq!(schedule.rate(3, 10), 0.01, "the cosine starts after the warm-up");
        assert!((schedule.rate(8, 35) - 0.005).abs() < 1e-7, "half way: {}", schedule.rate(8, 35));
        assert!(schedule.rate(12, 55) < 0.0003);
        // Without warm-up the cosine is the one of before (per epoch from the first).
        let plain = FusionConfig { warmup_epochs: 0, ..config };
        let schedule = Schedule::new(&plain, 5);
        assert_eq!(schedule.rate(1, 0), 0.01);
        let expected = (0.01f64 * 0.5 * (1.0 + (std::f64::consts::PI * 6.0 / 12.0).cos())) as f32;
        assert_eq!(schedule.rate(7, 30), expected);
        assert!(!Schedule::new(&FusionConfig::default(), 5).varies(), "the default never sets the rate");
    }

    #[test]
    fn plateaus_reduce_the_rate_and_min_improvement_ends_the_run_sooner() {
        let config = FusionConfig {
            learning_rate: 0.01,
            lr_schedule: LrSchedule::Plateau,
            plateau_patience: 2,
            plateau_factor: 0.5,
            patience: 5,
            min_improvement: 0.1,
            ..FusionConfig::default()
        };
        let mut schedule = Schedule::new(&config, 10);
        // Epoch 1 improves; 2-3 improve by less than 10%: a plateau; the rate halves.
        assert!(!schedule.end_epoch(1, 1.0));
        assert!(!schedule.end_epoch(2, 0.95));
        assert_eq!(schedule.rate(3, 20), 0.01);
        assert!(!schedule.end_epoch(3, 0.92));
        assert_eq!(schedule.rate(4, 30), 0.005);
        assert!(!schedule.end_epoch(4, 0.5), "an improvement");
        assert!(!schedule.end_epoch(5, 0.49));
        assert!(!schedule.end_epoch(6, 0.48));
        assert_eq!(schedule.rate(7, 60), 0.0025);
        assert!(!schedule.end_epoch(7, 0.47));
        assert!(!schedule.end_epoch(8, 0.46));
        assert!(schedule.end_epoch(9, 0.455), "5 epochs without a 10% improvement since epoch 4");
        // Any decrease counts without min_improvement.
        let any_decrease = FusionConfig { min_improvement: 0.0, ..config };
        let mut any = Schedule::new(&any_decrease, 10);
        assert!((1..=9).all(|e| !any.end_epoch(e, 1.0 - e as f64 * 0.01)));
    }

    /// Random training and held-out rows of 28 inputs and 5 labels, from `seed`, in the order
    /// the tests draw them: training inputs, training labels, held-out inputs, held-out labels.
    fn random_rows(seed: u64, n_train: usize, n_val: usize) -> [Vec<f32>; 4] {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut random = |n: usize| (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<f32>>();
        [random(n_train * 28), random(n_train * 5), random(n_val * 28), random(n_val * 5)]
    }

    /// `average_epochs` keeps the mean of the last epochs' students (the constant rate makes
    /// the student after epoch e the same in runs of any length), restarted by a round of
    /// rows among them; a distillation stopped before them keeps its best epoch.
    #[test]
    fn averaging_keeps_the_mean_of_the_last_students() {
        let [train_x, train_y, val_x, val_y] = random_rows(8, 300, 60);
        let data =
            Dataset { train_x: &train_x, train_y: &train_y, val_x: &val_x, val_y: &val_y, n_inputs: 28, n_actions: 5 };
        let init = MlpParams::new_random(&[28, 16, 5], &mut rand_chacha::ChaCha8Rng::seed_from_u64(9));
        let pool = pool(1);
        let run = |max_epochs: usize, average_epochs: usize, growth: Option<Growth>| {
            let config =
                FusionConfig { max_epochs, average_epochs, patience: 0, batch_size: 20, ..FusionConfig::default() };
            distill(&data, init.clone(), &config, &pool, &mut crate::NoObserver, growth).unwrap()
        };
        let students: Vec<MlpParams> = (3..=5).map(|e| run(e, 1, None).0).collect();
        let averaged = run(5, 3, None);
        assert_eq!((averaged.1, averaged.2, averaged.5), (5, 5, 3), "5 epochs, the last 3 averaged");
        let flat = |p: &MlpParams| p.tensors().flatten().copied().collect::<Vec<f32>>();
        let parts: Vec<Vec<f32>> = students.iter().map(flat).collect();
        let expected: Vec<f32> = (0..parts[0].len())
            .map(|i| ((f64::from(parts[0][i]) + f64::from(parts[1][i]) + f64::from(parts[2][i])) / 3.0) as f32)
            .collect();
        assert_eq!(flat(&averaged.0), expected, "the mean of the students after epochs 3, 4 and 5");
        assert_ne!(flat(&averaged.0), parts[2], "not the last student");
        assert_eq!(averaged.3, measure_fit(&averaged.0, &val_x, &val_y), "the fit is the mean's");
        // Off: the best epoch's student, as before.
        let best = run(5, 0, None);
        assert_eq!(best.5, 0);
        assert_eq!(best.0, run(best.2, 1, None).0);
        // A round after epoch 4 restarts the mean: epoch 5's student alone.
        let grown = |_: usize, _: &MlpParams| {
            Ok(Grown { train_x: train_x.clone(), train_y: train_y.clone(), val_x: Vec::new(), val_y: Vec::new() })
        };
        let (mut g1, mut g2) = (grown, grown);
        let restarted = run(5, 3, Some(Growth { after_epochs: vec![4], grow: &mut g1 }));
        let last = run(5, 1, Some(Growth { after_epochs: vec![4], grow: &mut g2 }));
        assert_eq!((restarted.0, restarted.5), (last.0, 1));
    }

    /// `epoch_rows` caps every epoch's steps, also after a round grows the data; at or above
    /// the rows it is every row, the same bits as 0.
    #[test]
    fn epoch_rows_bound_every_epoch_s_steps() {
        let [train_x, train_y, val_x, val_y] = random_rows(6, 1000, 100);
        let data =
            Dataset { train_x: &train_x, train_y: &train_y, val_x: &val_x, val_y: &val_y, n_inputs: 28, n_actions: 5 };
        let init = MlpParams::new_random(&[28, 16, 5], &mut rand_chacha::ChaCha8Rng::seed_from_u64(7));
        let base = FusionConfig { max_epochs: 3, patience: 0, batch_size: 10, ..FusionConfig::default() };
        let pool = pool(1);
        let run = |epoch_rows: usize, growth: Option<Growth>| {
            let config = FusionConfig { epoch_rows, ..base.clone() };
            distill(&data, init.clone(), &config, &pool, &mut crate::NoObserver, growth).unwrap()
        };
        let all = run(0, None);
        assert_eq!(all.4, 300, "3 epochs of 100 batches");
        let capped = run(250, None);
        assert_eq!(capped.4, 75, "3 epochs of 25 batches");
        assert_ne!(capped.0, all.0);
        let above = run(5000, None);
        assert_eq!((above.0, above.4), (all.0.clone(), 300), "every row: the bits of 0");
        // A round after epoch 1 doubles the training rows: the later epochs still take 250.
        let mut grow = |_: usize, _: &MlpParams| {
            Ok(Grown { train_x: train_x.clone(), train_y: train_y.clone(), val_x: Vec::new(), val_y: Vec::new() })
        };
        let grown = run(250, Some(Growth { after_epochs: vec![1], grow: &mut grow }));
        assert_eq!(grown.4, 75);
        let mut grow = |_: usize, _: &MlpParams| {
            Ok(Grown { train_x: train_x.clone(), train_y: train_y.clone(), val_x: Vec::new(), val_y: Vec::new() })
        };
        let uncapped = run(0, Some(Growth { after_epochs: vec![1], grow: &mut grow }));
        assert_eq!(uncapped.4, 100 + 200 + 200);
    }
}
