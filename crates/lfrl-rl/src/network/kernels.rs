//! Dense kernels for the small matrices of [`FastMlp`](super::FastMlp) and [`forward`](super::forward).
//!
//! Two matrix products cover forward and backward without transposing anything:
//! - [`gemm_nt`]: `C = act(A Bᵀ + bias)` with both operands contiguous along `k` (a layer's
//!   forward: activations `[batch, in]` times weights `[out, in]`);
//! - [`gemm_nn`]: `C = mask(A B)` with `A` of any strides and `B` contiguous along rows (weight
//!   gradients `dZᵀ X` and input gradients `dZ W`, masked by the ReLU of the layer below).
//!
//! Each has an AVX2+FMA path (register-blocked micro-kernels, chosen at run time when the CPU has
//! the features) and a portable path. Neither allocates or spawns threads, and each always sums
//! in the same order, so the same inputs give the same bits on a given machine.
//! (`matrixmultiply::sgemm` allocates its packing buffers on every call, and at these sizes
//! packing costs more than it saves, so it is not used.)

/// Which instruction set the kernels use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Isa {
    /// Plain loops (any CPU).
    Portable,
    /// 256-bit AVX2 with fused multiply-add.
    #[cfg(target_arch = "x86_64")]
    Avx2Fma,
}

impl Isa {
    /// The best instruction set of this CPU (cached by `std`; cheap to call).
    pub(crate) fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                return Isa::Avx2Fma;
            }
        }
        Isa::Portable
    }
}

/// `c[i*ldc + j] = act(bias[j] + Σ_p a[i*lda + p] * b[j*ldb + p])` for `i < m`, `j < n`, `p < k`,
/// where `act` is ReLU if `relu` and the identity otherwise.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm_nt(
    isa: Isa,
    (m, n, k): (usize, usize, usize),
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    bias: &[f32],
    relu: bool,
    c: &mut [f32],
    ldc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(bias.len() >= n, "bias of {} values for {n} columns", bias.len());
    assert!(ldc >= n && c.len() >= (m - 1) * ldc + n, "c too small for [{m}, {n}] with ldc {ldc}");
    if k > 0 {
        assert!(lda >= k && a.len() >= (m - 1) * lda + k, "a too small for [{m}, {k}] with lda {lda}");
        assert!(ldb >= k && b.len() >= (n - 1) * ldb + k, "b too small for [{n}, {k}] with ldb {ldb}");
    }
    match isa {
        Isa::Portable => gemm_nt_portable((m, n, k), a, lda, b, ldb, bias, relu, c, ldc),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the features were detected at run time and every index the kernel touches
        // was bounds-checked above.
        Isa::Avx2Fma => unsafe {
            avx2::gemm_nt(
                (m, n, k),
                a.as_ptr(),
                lda,
                b.as_ptr(),
                ldb,
                bias.as_ptr(),
                relu,
                c.as_mut_ptr(),
                ldc,
            )
        },
    }
}

/// `c[i*ldc + j] = mask_ij * Σ_p a[i*rsa + p*csa] * b[p*ldb + j]` for `i < m`, `j < n`, `p < k`,
/// where `mask_ij = (h[i*ldh + j] > 0)` if `mask = Some((h, ldh))` and 1 otherwise.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm_nn(
    isa: Isa,
    (m, n, k): (usize, usize, usize),
    a: &[f32],
    (rsa, csa): (usize, usize),
    b: &[f32],
    ldb: usize,
    mask: Option<(&[f32], usize)>,
    c: &mut [f32],
    ldc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(ldc >= n && c.len() >= (m - 1) * ldc + n, "c too small for [{m}, {n}] with ldc {ldc}");
    if k > 0 {
        assert!(a.len() > (m - 1) * rsa + (k - 1) * csa, "a too small for [{m}, {k}] with strides ({rsa}, {csa})");
        assert!(ldb >= n && b.len() >= (k - 1) * ldb + n, "b too small for [{k}, {n}] with ldb {ldb}");
    }
    if let Some((h, ldh)) = mask {
        assert!(ldh >= n && h.len() >= (m - 1) * ldh + n, "mask too small for [{m}, {n}] with ldh {ldh}");
    }
    match isa {
        Isa::Portable => gemm_nn_portable((m, n, k), a, (rsa, csa), b, ldb, mask, c, ldc),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the features were detected at run time and every index the kernel touches
        // was bounds-checked above.
        Isa::Avx2Fma => unsafe {
            let (h, ldh) = mask.map_or((std::ptr::null(), 0), |(h, ldh)| (h.as_ptr(), ldh));
            avx2::gemm_nn((m, n, k), a.as_ptr(), (rsa, csa), b.as_ptr(), ldb, (h, ldh), c.as_mut_ptr(), ldc)
        },
    }
}

/// `max(z, 0)`, and 0 for NaN (as `maxps` does).
#[inline(always)]
fn relu_of(z: f32) -> f32 {
    if z > 0.0 { z } else { 0.0 }
}

#[allow(clippy::too_many_arguments)]
fn gemm_nt_portable(
    (m, n, k): (usize, usize, usize),
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    bias: &[f32],
    relu: bool,
    c: &mut [f32],
    ldc: usize,
) {
    for i in 0..m {
        let a_row = &a[i * lda..i * lda + k];
        for j in 0..n {
            let b_row = &b[j * ldb..j * ldb + k];
            let mut sum = 0.0f32;
            for (x, w) in a_row.iter().zip(b_row) {
                sum += x * w;
            }
            let z = sum + bias[j];
            c[i * ldc + j] = if relu { relu_of(z) } else { z };
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn gemm_nn_portable(
    (m, n, k): (usize, usize, usize),
    a: &[f32],
    (rsa, csa): (usize, usize),
    b: &[f32],
    ldb: usize,
    mask: Option<(&[f32], usize)>,
    c: &mut [f32],
    ldc: usize,
) {
    for i in 0..m {
        let c_row = &mut c[i * ldc..i * ldc + n];
        c_row.fill(0.0);
        for p in 0..k {
            let a_ip = a[i * rsa + p * csa];
            for (c_ij, b_pj) in c_row.iter_mut().zip(&b[p * ldb..p * ldb + n]) {
                *c_ij += a_ip * b_pj;
            }
        }
        if let Some((h, ldh)) = mask {
            for (c_ij, h_ij) in c_row.iter_mut().zip(&h[i * ldh..i * ldh + n]) {
                *c_ij = if *h_ij > 0.0 { *c_ij } else { 0.0 };
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    //! AVX2+FMA micro-kernels. Every function requires the `avx2` and `fma` features and that
    //! all indices the public-in-crate wrappers checked are in bounds.

    use std::arch::x86_64::*;

    /// Lane masks for a trailing partial vector of `r` lanes (`MASKS[r]`), as `maskload` wants.
    const fn lane_mask(r: usize) -> [i32; 8] {
        let mut m = [0i32; 8];
        let mut i = 0;
        while i < r {
            m[i] = -1;
            i += 1;
        }
        m
    }
    const MASKS: [[i32; 8]; 9] = [
        lane_mask(0),
        lane_mask(1),
        lane_mask(2),
        lane_mask(3),
        lane_mask(4),
        lane_mask(5),
        lane_mask(6),
        lane_mask(7),
        lane_mask(8),
    ];

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn mask_of(lanes: usize) -> __m256i {
        // SAFETY: MASKS[lanes] is 8 i32s = 32 readable bytes.
        unsafe { _mm256_loadu_si256(MASKS[lanes].as_ptr().cast()) }
    }

    /// Sum of the 8 lanes, in a fixed order.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn hsum(v: __m256) -> f32 {
        let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
        let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
        let s = _mm_add_ss(s, _mm_shuffle_ps::<1>(s, s));
        _mm_cvtss_f32(s)
    }

    /// Lane sums of four vectors, `[Σv0, Σv1, Σv2, Σv3]`.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn hsum4(v: &[__m256; 4]) -> __m128 {
        let t01 = _mm256_hadd_ps(v[0], v[1]);
        let t23 = _mm256_hadd_ps(v[2], v[3]);
        let t = _mm256_hadd_ps(t01, t23);
        _mm_add_ps(_mm256_castps256_ps128(t), _mm256_extractf128_ps::<1>(t))
    }

    /// See [`super::gemm_nt`].
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gemm_nt(
        (m, n, k): (usize, usize, usize),
        a: *const f32,
        lda: usize,
        b: *const f32,
        ldb: usize,
        bias: *const f32,
        relu: bool,
        c: *mut f32,
        ldc: usize,
    ) {
        let ctx = NtCtx { k, lda, ldb, ldc, relu, kmask: mask_of(k % 8) };
        let mut i = 0;
        // SAFETY (all calls): rows i..i+MR < m and the columns < n are in bounds (checked by the caller).
        unsafe {
            while i + 3 <= m {
                nt_rows::<3>(&ctx, n, a.add(i * lda), b, bias, c.add(i * ldc));
                i += 3;
            }
            match m - i {
                2 => nt_rows::<2>(&ctx, n, a.add(i * lda), b, bias, c.add(i * ldc)),
                1 => nt_rows_single(&ctx, n, a.add(i * lda), b, bias, c.add(i * ldc)),
                _ => {}
            }
        }
    }

    struct NtCtx {
        k: usize,
        lda: usize,
        ldb: usize,
        ldc: usize,
        relu: bool,
        kmask: __m256i,
    }

    /// `MR` rows of `C`, all columns, in blocks of 4 columns then single columns.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn nt_rows<const MR: usize>(
        ctx: &NtCtx,
        n: usize,
        a: *const f32,
        b: *const f32,
        bias: *const f32,
        c: *mut f32,
    ) {
        let mut j = 0;
        // SAFETY: columns j..j+NR < n.
        unsafe {
            while j + 4 <= n {
                nt_block::<MR, 4>(ctx, a, b.add(j * ctx.ldb), bias.add(j), c.add(j));
                j += 4;
            }
            while j < n {
                nt_block::<MR, 1>(ctx, a, b.add(j * ctx.ldb), bias.add(j), c.add(j));
                j += 1;
            }
        }
    }

    /// One row of `C` (a single sample): 8 columns at a time keeps 8 FMA chains in flight.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn nt_rows_single(ctx: &NtCtx, n: usize, a: *const f32, b: *const f32, bias: *const f32, c: *mut f32) {
        let mut j = 0;
        // SAFETY: columns j..j+NR < n.
        unsafe {
            while j + 8 <= n {
                nt_block::<1, 8>(ctx, a, b.add(j * ctx.ldb), bias.add(j), c.add(j));
                j += 8;
            }
            while j + 4 <= n {
                nt_block::<1, 4>(ctx, a, b.add(j * ctx.ldb), bias.add(j), c.add(j));
                j += 4;
            }
            while j < n {
                nt_block::<1, 1>(ctx, a, b.add(j * ctx.ldb), bias.add(j), c.add(j));
                j += 1;
            }
        }
    }

    /// `C[0..MR, 0..NR] = act(bias + A[0..MR, :] B[0..NR, :]ᵀ)`: 8 lanes of `k` per step, lanes
    /// summed at the end.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn nt_block<const MR: usize, const NR: usize>(
        ctx: &NtCtx,
        a: *const f32,
        b: *const f32,
        bias: *const f32,
        c: *mut f32,
    ) {
        let mut acc = [[_mm256_setzero_ps(); NR]; MR];
        let mut p = 0;
        // SAFETY: p + 8 <= k for full loads; the masked load touches only lanes p..k.
        unsafe {
            while p + 8 <= ctx.k {
                let mut bv = [_mm256_setzero_ps(); NR];
                for (jj, v) in bv.iter_mut().enumerate() {
                    *v = _mm256_loadu_ps(b.add(jj * ctx.ldb + p));
                }
                for (r, acc_r) in acc.iter_mut().enumerate() {
                    let av = _mm256_loadu_ps(a.add(r * ctx.lda + p));
                    for (acc_rj, v) in acc_r.iter_mut().zip(&bv) {
                        *acc_rj = _mm256_fmadd_ps(av, *v, *acc_rj);
                    }
                }
                p += 8;
            }
            if p < ctx.k {
                let mut bv = [_mm256_setzero_ps(); NR];
                for (jj, v) in bv.iter_mut().enumerate() {
                    *v = _mm256_maskload_ps(b.add(jj * ctx.ldb + p), ctx.kmask);
                }
                for (r, acc_r) in acc.iter_mut().enumerate() {
                    let av = _mm256_maskload_ps(a.add(r * ctx.lda + p), ctx.kmask);
                    for (acc_rj, v) in acc_r.iter_mut().zip(&bv) {
                        *acc_rj = _mm256_fmadd_ps(av, *v, *acc_rj);
                    }
                }
            }
        }
        for (r, acc_r) in acc.iter().enumerate() {
            // SAFETY: row r < MR and columns < NR of C, bias[0..NR], are in bounds.
            unsafe {
                let c_row = c.add(r * ctx.ldc);
                if NR.is_multiple_of(4) {
                    for q in 0..NR / 4 {
                        let quad = [acc_r[4 * q], acc_r[4 * q + 1], acc_r[4 * q + 2], acc_r[4 * q + 3]];
                        let mut z = _mm_add_ps(hsum4(&quad), _mm_loadu_ps(bias.add(4 * q)));
                        if ctx.relu {
                            z = _mm_max_ps(z, _mm_setzero_ps());
                        }
                        _mm_storeu_ps(c_row.add(4 * q), z);
                    }
                } else {
                    for (jj, v) in acc_r.iter().enumerate() {
                        let z = hsum(*v) + *bias.add(jj);
                        *c_row.add(jj) = if ctx.relu { super::relu_of(z) } else { z };
                    }
                }
            }
        }
    }

    /// See [`super::gemm_nn`]; `h` is null when there is no mask.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gemm_nn(
        (m, n, k): (usize, usize, usize),
        a: *const f32,
        (rsa, csa): (usize, usize),
        b: *const f32,
        ldb: usize,
        (h, ldh): (*const f32, usize),
        c: *mut f32,
        ldc: usize,
    ) {
        let ctx = NnCtx { k, csa, ldb, h, ldh, ldc, rsa };
        let mut i = 0;
        // SAFETY (all calls): rows i..i+MR < m are in bounds (checked by the caller).
        unsafe {
            while i + 6 <= m {
                nn_rows::<6>(&ctx, n, a.add(i * rsa), b, i, c.add(i * ldc));
                i += 6;
            }
            let a = a.add(i * rsa);
            let c = c.add(i * ldc);
            match m - i {
                5 => nn_rows::<5>(&ctx, n, a, b, i, c),
                4 => nn_rows::<4>(&ctx, n, a, b, i, c),
                3 => nn_rows::<3>(&ctx, n, a, b, i, c),
                2 => nn_rows::<2>(&ctx, n, a, b, i, c),
                1 => nn_rows::<1>(&ctx, n, a, b, i, c),
                _ => {}
            }
        }
    }

    struct NnCtx {
        k: usize,
        rsa: usize,
        csa: usize,
        ldb: usize,
        h: *const f32,
        ldh: usize,
        ldc: usize,
    }

    /// `MR` rows of `C` starting at row `i`: 16 columns at a time, then 8, then a masked rest.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn nn_rows<const MR: usize>(ctx: &NnCtx, n: usize, a: *const f32, b: *const f32, i: usize, c: *mut f32) {
        let mut j = 0;
        // SAFETY: columns j..j+8*NV <= n, or the masked columns j..n.
        unsafe {
            while j + 16 <= n {
                nn_block::<MR, 2, false>(ctx, a, b.add(j), i, j, 8, c.add(j));
                j += 16;
            }
            if j + 8 <= n {
                nn_block::<MR, 1, false>(ctx, a, b.add(j), i, j, 8, c.add(j));
                j += 8;
            }
            if j < n {
                nn_block::<MR, 1, true>(ctx, a, b.add(j), i, j, n - j, c.add(j));
            }
        }
    }

    /// `C[0..MR, 0..8*NV] = mask(A[0..MR, :] B[:, 0..8*NV])`, one broadcast of `A` and `NV`
    /// loads of `B` per step of `k`. With `MASKED`, only the first `lanes` (< 8) columns exist.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn nn_block<const MR: usize, const NV: usize, const MASKED: bool>(
        ctx: &NnCtx,
        a: *const f32,
        b: *const f32,
        i: usize,
        j: usize,
        lanes: usize,
        c: *mut f32,
    ) {
        let cmask = mask_of(lanes);
        let mut acc = [[_mm256_setzero_ps(); NV]; MR];
        // SAFETY: p < k, rows < MR, and columns within the block (masked past `lanes`).
        unsafe {
            for p in 0..ctx.k {
                let b_row = b.add(p * ctx.ldb);
                let mut bv = [_mm256_setzero_ps(); NV];
                for (v, b_v) in bv.iter_mut().enumerate() {
                    *b_v = if MASKED { _mm256_maskload_ps(b_row, cmask) } else { _mm256_loadu_ps(b_row.add(8 * v)) };
                }
                for (r, acc_r) in acc.iter_mut().enumerate() {
                    let av = _mm256_broadcast_ss(&*a.add(r * ctx.rsa + p * ctx.csa));
                    for (acc_rv, b_v) in acc_r.iter_mut().zip(&bv) {
                        *acc_rv = _mm256_fmadd_ps(av, *b_v, *acc_rv);
                    }
                }
            }
            for (r, acc_r) in acc.iter().enumerate() {
                let c_row = c.add(r * ctx.ldc);
                for (v, &acc_rv) in acc_r.iter().enumerate() {
                    let mut out = acc_rv;
                    if !ctx.h.is_null() {
                        let h_ptr = ctx.h.add((i + r) * ctx.ldh + j + 8 * v);
                        let hv = if MASKED { _mm256_maskload_ps(h_ptr, cmask) } else { _mm256_loadu_ps(h_ptr) };
                        out = _mm256_and_ps(out, _mm256_cmp_ps::<_CMP_GT_OQ>(hv, _mm256_setzero_ps()));
                    }
                    if MASKED {
                        _mm256_maskstore_ps(c_row, cmask, out);
                    } else {
                        _mm256_storeu_ps(c_row.add(8 * v), out);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random(len: usize, rng: &mut impl Rng) -> Vec<f32> {
        (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect()
    }

    fn isas() -> Vec<Isa> {
        let mut isas = vec![Isa::Portable];
        if Isa::detect() != Isa::Portable {
            isas.push(Isa::detect());
        }
        isas
    }

    fn assert_close(got: &[f32], want: &[f64], what: &str) {
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!((f64::from(*g) - w).abs() <= 1e-5 * (1.0 + w.abs()), "{what}[{i}]: {g} vs {w}");
        }
    }

    #[test]
    fn gemm_nt_matches_naive_on_awkward_shapes() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for isa in isas() {
            for &(m, n, k) in &[(1, 5, 28), (7, 13, 3), (64, 64, 64), (5, 4, 17), (3, 9, 8), (2, 1, 1), (4, 3, 0)] {
                let (lda, ldb, ldc) = (k + 2, k + 1, n + 3);
                let a = random(m * lda, &mut rng);
                let b = random(n * ldb, &mut rng);
                let bias = random(n, &mut rng);
                for relu in [false, true] {
                    let mut c = vec![f32::NAN; m * ldc];
                    gemm_nt(isa, (m, n, k), &a, lda, &b, ldb, &bias, relu, &mut c, ldc);
                    for i in 0..m {
                        let want: Vec<f64> = (0..n)
                            .map(|j| {
                                let z = f64::from(bias[j])
                                    + (0..k).map(|p| f64::from(a[i * lda + p]) * f64::from(b[j * ldb + p])).sum::<f64>();
                                if relu { z.max(0.0) } else { z }
                            })
                            .collect();
                        assert_close(&c[i * ldc..i * ldc + n], &want, &format!("{isa:?} nt {m}x{n}x{k} row {i}"));
                        assert!(c[i * ldc + n..(i + 1) * ldc].iter().all(|x| x.is_nan()), "wrote past n");
                    }
                }
            }
        }
    }

    #[test]
    fn gemm_nn_matches_naive_on_awkward_shapes() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        for isa in isas() {
            for &(m, n, k) in &[(1, 64, 5), (64, 28, 64), (7, 13, 3), (6, 16, 1), (11, 25, 9), (3, 7, 0)] {
                for transposed_a in [false, true] {
                    // A stored row-major [m, k] or as the transpose of a row-major [k, m].
                    let (rsa, csa) = if transposed_a { (1, m + 1) } else { (k + 1, 1) };
                    let a = random((m + 1) * (k + 1) + 1, &mut rng);
                    let (ldb, ldc, ldh) = (n + 2, n + 1, n + 3);
                    let b = random(k.max(1) * ldb, &mut rng);
                    let h = random(m * ldh, &mut rng);
                    for masked in [false, true] {
                        let mask = masked.then_some((&h[..], ldh));
                        let mut c = vec![f32::NAN; m * ldc];
                        gemm_nn(isa, (m, n, k), &a, (rsa, csa), &b, ldb, mask, &mut c, ldc);
                        for i in 0..m {
                            let want: Vec<f64> = (0..n)
                                .map(|j| {
                                    let s: f64 = (0..k)
                                        .map(|p| f64::from(a[i * rsa + p * csa]) * f64::from(b[p * ldb + j]))
                                        .sum();
                                    if masked && h[i * ldh + j] <= 0.0 { 0.0 } else { s }
                                })
                                .collect();
                            let what = format!("{isa:?} nn {m}x{n}x{k} t{transposed_a} m{masked} row {i}");
                            assert_close(&c[i * ldc..i * ldc + n], &want, &what);
                            assert!(c[i * ldc + n..(i + 1) * ldc].iter().all(|x| x.is_nan()), "wrote past n");
                        }
                    }
                }
            }
        }
    }
}
