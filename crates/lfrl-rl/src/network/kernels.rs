//! Dense kernels for the small matrices of [`FastMlp`](super::FastMlp) and [`forward`](super::forward).
//!
//! Two matrix products cover forward and backward without transposing anything, on matrices
//! described by [`Mat`] (read) and [`MatMut`] (written), slices with their shape and strides:
//! - [`gemm_nt`]: `C = act(A Bᵀ + bias)` with both operands contiguous along `k` (a layer's
//!   forward: activations `[batch, in]` times weights `[out, in]`);
//! - [`gemm_nn`]: `C = mask(A B)` with `A` of any strides (e.g. [`Mat::t`]) and `B` contiguous
//!   along rows (weight gradients `dZᵀ X` and input gradients `dZ W`, masked by the ReLU of the
//!   layer below).
//!
//! Each has an AVX2+FMA path (register-blocked micro-kernels, chosen at run time when the CPU has
//! the features) and a portable path; [`gemm_nn`] also has an AVX-512 path, which computes every
//! element by the same chain of fused multiply-adds as the AVX2 one, and so the same bits. Neither allocates or spawns threads, and each always sums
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

/// A matrix to read: element `(i, j)` of `[rows, cols]` is `data[i * row_stride + j * col_stride]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Mat<'a> {
    pub(crate) data: &'a [f32],
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    pub(crate) row_stride: usize,
    pub(crate) col_stride: usize,
}

impl<'a> Mat<'a> {
    /// `[rows, cols]` row-major, rows `ld` apart (`data` may hold more).
    pub(crate) fn strided(data: &'a [f32], rows: usize, cols: usize, ld: usize) -> Mat<'a> {
        Mat { data, rows, cols, row_stride: ld, col_stride: 1 }
    }

    /// `[rows, cols]` row-major, rows contiguous (`data` may hold more).
    pub(crate) fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Mat<'a> {
        Mat::strided(data, rows, cols, cols)
    }

    /// The `[cols, rows]` transpose, without copying.
    pub(crate) fn t(self) -> Mat<'a> {
        Mat { rows: self.cols, cols: self.rows, row_stride: self.col_stride, col_stride: self.row_stride, ..self }
    }

    /// Panics unless every element is inside `data`.
    fn assert_in_bounds(&self, what: &str) {
        if self.rows > 0 && self.cols > 0 {
            let last = (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride;
            assert!(
                self.data.len() > last,
                "{what} too small for [{}, {}] with strides ({}, {})",
                self.rows,
                self.cols,
                self.row_stride,
                self.col_stride
            );
        }
    }

    /// Panics unless the rows are contiguous and do not overlap, and every element is in `data`.
    fn assert_rows_contiguous(&self, what: &str) {
        assert!(
            self.col_stride == 1 && (self.rows <= 1 || self.row_stride >= self.cols),
            "{what}: rows must be contiguous"
        );
        self.assert_in_bounds(what);
    }
}

/// A matrix to write: `[rows, cols]` row-major, rows `ld` apart.
#[derive(Debug)]
pub(crate) struct MatMut<'a> {
    pub(crate) data: &'a mut [f32],
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    pub(crate) ld: usize,
}

impl<'a> MatMut<'a> {
    /// `[rows, cols]` row-major, rows `ld` apart (`data` may hold more).
    pub(crate) fn strided(data: &'a mut [f32], rows: usize, cols: usize, ld: usize) -> MatMut<'a> {
        MatMut { data, rows, cols, ld }
    }

    /// `[rows, cols]` row-major, rows contiguous (`data` may hold more).
    pub(crate) fn row_major(data: &'a mut [f32], rows: usize, cols: usize) -> MatMut<'a> {
        MatMut::strided(data, rows, cols, cols)
    }

    /// Panics unless every element is inside `data` and rows do not overlap.
    fn assert_in_bounds(&self) {
        let (m, n, ldc) = (self.rows, self.cols, self.ld);
        if m > 0 && n > 0 {
            assert!(ldc >= n && self.data.len() >= (m - 1) * ldc + n, "c too small for [{m}, {n}] with ldc {ldc}");
        }
    }
}

/// `c = act(a bᵀ + bias)`: `c[i, j] = act(bias[j] + Σ_p a[i, p] * b[j, p])` for `a` `[m, k]`,
/// `b` `[n, k]` (both with contiguous rows), `c` `[m, n]`; `act` is ReLU if `relu`, else the
/// identity.
pub(crate) fn gemm_nt(isa: Isa, a: Mat<'_>, b: Mat<'_>, bias: &[f32], relu: bool, c: MatMut<'_>) {
    let (m, n, k) = (a.rows, b.rows, a.cols);
    assert!(
        b.cols == k && c.rows == m && c.cols == n,
        "gemm_nt of [{m}, {k}] by [{n}, {}]ᵀ into [{}, {}]",
        b.cols,
        c.rows,
        c.cols
    );
    if m == 0 || n == 0 {
        return;
    }
    assert!(bias.len() >= n, "bias of {} values for {n} columns", bias.len());
    c.assert_in_bounds();
    a.assert_rows_contiguous("a");
    b.assert_rows_contiguous("b");
    match isa {
        Isa::Portable => gemm_nt_portable(a, b, bias, relu, c),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the features were detected at run time and every index the kernel touches
        // was bounds-checked above.
        Isa::Avx2Fma => unsafe { avx2::gemm_nt(a, b, bias, relu, c) },
    }
}

/// What [`gemm_nn`] does to each element of the product before storing it.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Epilogue<'a> {
    /// Store the product.
    Store,
    /// Zero element `(i, j)` unless `h[i*ldh + j] > 0` (the ReLU derivative of a hidden layer).
    ReluMask {
        /// Post-ReLU activations, row-major.
        h: &'a [f32],
        /// Row stride of `h`.
        ldh: usize,
    },
    /// Add `bias[j]`, then apply ReLU if `relu`.
    Bias {
        /// One value per column.
        bias: &'a [f32],
        /// Whether to clamp at zero.
        relu: bool,
    },
}

/// `c = epilogue(a b)`: `c[i, j] = epilogue(Σ_p a[i, p] * b[p, j])` for `a` `[m, k]` of any
/// strides, `b` `[k, n]` with contiguous rows, `c` `[m, n]`.
pub(crate) fn gemm_nn(isa: Isa, a: Mat<'_>, b: Mat<'_>, epilogue: Epilogue<'_>, c: MatMut<'_>) {
    let (m, n, k) = (a.rows, b.cols, a.cols);
    assert!(
        b.rows == k && c.rows == m && c.cols == n,
        "gemm_nn of [{m}, {k}] by [{}, {n}] into [{}, {}]",
        b.rows,
        c.rows,
        c.cols
    );
    if m == 0 || n == 0 {
        return;
    }
    c.assert_in_bounds();
    a.assert_in_bounds("a");
    b.assert_rows_contiguous("b");
    match epilogue {
        Epilogue::Store => {}
        Epilogue::ReluMask { h, ldh } => {
            assert!(ldh >= n && h.len() >= (m - 1) * ldh + n, "mask too small for [{m}, {n}] with ldh {ldh}")
        }
        Epilogue::Bias { bias, .. } => assert!(bias.len() >= n, "bias of {} values for {n} columns", bias.len()),
    }
    match isa {
        Isa::Portable => gemm_nn_portable(a, b, epilogue, c),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the features were detected at run time and every index the kernel touches
        // was bounds-checked above.
        // The 512-bit kernel sums every element in the same order, so it gives the same bits.
        Isa::Avx2Fma => unsafe {
            if avx512::available() { avx512::gemm_nn(a, b, epilogue, c) } else { avx2::gemm_nn(a, b, epilogue, c) }
        },
    }
}

/// `dst[c*rows + r] = src[r*cols + c]`: the `[cols, rows]` transpose of a row-major `[rows, cols]`.
pub(crate) fn transpose(isa: Isa, src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
    let (src, dst) = (&src[..rows * cols], &mut dst[..rows * cols]);
    match isa {
        Isa::Portable => transpose_block(src, rows, cols, dst, (0, rows), (0, cols)),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the features were detected at run time; the slices hold rows * cols values.
        Isa::Avx2Fma => unsafe { avx2::transpose(src, rows, cols, dst) },
    }
}

/// [`transpose`] of the rows `r0..r1` and columns `c0..c1` only.
fn transpose_block(
    src: &[f32],
    rows: usize,
    cols: usize,
    dst: &mut [f32],
    (r0, r1): (usize, usize),
    (c0, c1): (usize, usize),
) {
    for r in r0..r1 {
        for c in c0..c1 {
            dst[c * rows + r] = src[r * cols + c];
        }
    }
}

/// `max(z, 0)`, and 0 for NaN (as `maxps` does).
#[inline(always)]
fn relu_of(z: f32) -> f32 {
    if z > 0.0 { z } else { 0.0 }
}

fn gemm_nt_portable(a: Mat<'_>, b: Mat<'_>, bias: &[f32], relu: bool, c: MatMut<'_>) {
    let (m, n, k) = (a.rows, b.rows, a.cols);
    let (lda, ldb, ldc) = (a.row_stride, b.row_stride, c.ld);
    let (a, b, c) = (a.data, b.data, c.data);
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

fn gemm_nn_portable(a: Mat<'_>, b: Mat<'_>, epilogue: Epilogue<'_>, c: MatMut<'_>) {
    let (m, n, k) = (a.rows, b.cols, a.cols);
    let (rsa, csa, ldb, ldc) = (a.row_stride, a.col_stride, b.row_stride, c.ld);
    let (a, b, c) = (a.data, b.data, c.data);
    for i in 0..m {
        let c_row = &mut c[i * ldc..i * ldc + n];
        c_row.fill(0.0);
        for p in 0..k {
            let a_ip = a[i * rsa + p * csa];
            for (c_ij, b_pj) in c_row.iter_mut().zip(&b[p * ldb..p * ldb + n]) {
                *c_ij += a_ip * b_pj;
            }
        }
        apply_epilogue(epilogue, i, c_row);
    }
}

/// The portable [`Epilogue`] of row `i` of the product.
fn apply_epilogue(epilogue: Epilogue<'_>, i: usize, c_row: &mut [f32]) {
    let n = c_row.len();
    match epilogue {
        Epilogue::Store => {}
        Epilogue::ReluMask { h, ldh } => {
            for (c_ij, h_ij) in c_row.iter_mut().zip(&h[i * ldh..i * ldh + n]) {
                *c_ij = if *h_ij > 0.0 { *c_ij } else { 0.0 };
            }
        }
        Epilogue::Bias { bias, relu } => {
            for (c_ij, b_j) in c_row.iter_mut().zip(bias) {
                let z = *c_ij + b_j;
                *c_ij = if relu { relu_of(z) } else { z };
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    //! AVX2+FMA micro-kernels. Every function requires the `avx2` and `fma` features and that
    //! all indices the public-in-crate wrappers checked are in bounds.

    use std::arch::x86_64::*;

    use super::{Mat, MatMut};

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

    /// See [`super::gemm_nt`]; the shapes and bounds must have been checked.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gemm_nt(a: Mat<'_>, b: Mat<'_>, bias: &[f32], relu: bool, c: MatMut<'_>) {
        let (m, n, k) = (a.rows, b.rows, a.cols);
        let (lda, ldc) = (a.row_stride, c.ld);
        let ctx = NtCtx { k, lda, ldb: b.row_stride, ldc, relu, kmask: mask_of(k % 8) };
        let (a, b, bias, c) = (a.data.as_ptr(), b.data.as_ptr(), bias.as_ptr(), c.data.as_mut_ptr());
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
                // MR rows of A in registers, then one column of B at a time: MR * NR + MR + 1
                // registers.
                let mut av = [_mm256_setzero_ps(); MR];
                for (r, v) in av.iter_mut().enumerate() {
                    *v = _mm256_loadu_ps(a.add(r * ctx.lda + p));
                }
                for jj in 0..NR {
                    let bv = _mm256_loadu_ps(b.add(jj * ctx.ldb + p));
                    for (acc_r, v) in acc.iter_mut().zip(&av) {
                        acc_r[jj] = _mm256_fmadd_ps(*v, bv, acc_r[jj]);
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

    /// [`super::Epilogue`] with raw pointers.
    #[derive(Clone, Copy)]
    pub(super) enum NnEpilogue {
        Store,
        ReluMask(*const f32, usize),
        Bias(*const f32, bool),
    }

    /// See [`super::gemm_nn`]; the shapes and bounds must have been checked.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gemm_nn(a: Mat<'_>, b: Mat<'_>, epilogue: super::Epilogue<'_>, c: MatMut<'_>) {
        let (m, n) = (a.rows, b.cols);
        let ctx = NnCtx::new(&a, &b, epilogue, &c);
        let (rsa, ldc) = (ctx.rsa, ctx.ldc);
        let (a, b, c) = (a.data.as_ptr(), b.data.as_ptr(), c.data.as_mut_ptr());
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

    /// What the micro-kernels of a `gemm_nn` share (both the AVX2 and the AVX-512 ones).
    pub(super) struct NnCtx {
        pub(super) k: usize,
        pub(super) rsa: usize,
        pub(super) csa: usize,
        pub(super) ldb: usize,
        pub(super) epilogue: NnEpilogue,
        pub(super) ldc: usize,
    }

    impl NnCtx {
        pub(super) fn new(a: &Mat<'_>, b: &Mat<'_>, epilogue: super::Epilogue<'_>, c: &MatMut<'_>) -> NnCtx {
            let epilogue = match epilogue {
                super::Epilogue::Store => NnEpilogue::Store,
                super::Epilogue::ReluMask { h, ldh } => NnEpilogue::ReluMask(h.as_ptr(), ldh),
                super::Epilogue::Bias { bias, relu } => NnEpilogue::Bias(bias.as_ptr(), relu),
            };
            NnCtx { k: a.cols, rsa: a.row_stride, csa: a.col_stride, ldb: b.row_stride, epilogue, ldc: c.ld }
        }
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

    /// `C[0..MR, 0..8*NV] = epilogue(A[0..MR, :] B[:, 0..8*NV])`, one broadcast of `A` and `NV`
    /// loads of `B` per step of `k`. With `MASKED`, only the first `lanes` (< 8) columns exist.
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
        // SAFETY: p < k, rows < MR, and columns within the block (masked past `lanes`).
        let load =
            |ptr: *const f32| unsafe { if MASKED { _mm256_maskload_ps(ptr, cmask) } else { _mm256_loadu_ps(ptr) } };
        let mut acc = [[_mm256_setzero_ps(); NV]; MR];
        // SAFETY: as above.
        unsafe {
            for p in 0..ctx.k {
                let b_row = b.add(p * ctx.ldb);
                let mut bv = [_mm256_setzero_ps(); NV];
                for (v, b_v) in bv.iter_mut().enumerate() {
                    *b_v = load(b_row.add(8 * v));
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
                    let out = match ctx.epilogue {
                        NnEpilogue::Store => acc_rv,
                        NnEpilogue::ReluMask(h, ldh) => {
                            let hv = load(h.add((i + r) * ldh + j + 8 * v));
                            _mm256_and_ps(acc_rv, _mm256_cmp_ps::<_CMP_GT_OQ>(hv, _mm256_setzero_ps()))
                        }
                        NnEpilogue::Bias(bias, relu) => {
                            let z = _mm256_add_ps(acc_rv, load(bias.add(j + 8 * v)));
                            if relu { _mm256_max_ps(z, _mm256_setzero_ps()) } else { z }
                        }
                    };
                    if MASKED {
                        _mm256_maskstore_ps(c_row, cmask, out);
                    } else {
                        _mm256_storeu_ps(c_row.add(8 * v), out);
                    }
                }
            }
        }
    }

    /// See [`super::transpose`]: 8x8 tiles through registers, scalar edges.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn transpose(src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
        let (full_rows, full_cols) = (rows / 8 * 8, cols / 8 * 8);
        let (s, d) = (src.as_ptr(), dst.as_mut_ptr());
        for r0 in (0..full_rows).step_by(8) {
            for c0 in (0..full_cols).step_by(8) {
                // SAFETY: rows r0..r0+8 and columns c0..c0+8 exist in both matrices.
                unsafe {
                    let row = |i: usize| _mm256_loadu_ps(s.add((r0 + i) * cols + c0));
                    let (t0, t1) = (_mm256_unpacklo_ps(row(0), row(1)), _mm256_unpackhi_ps(row(0), row(1)));
                    let (t2, t3) = (_mm256_unpacklo_ps(row(2), row(3)), _mm256_unpackhi_ps(row(2), row(3)));
                    let (t4, t5) = (_mm256_unpacklo_ps(row(4), row(5)), _mm256_unpackhi_ps(row(4), row(5)));
                    let (t6, t7) = (_mm256_unpacklo_ps(row(6), row(7)), _mm256_unpackhi_ps(row(6), row(7)));
                    let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
                    let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
                    let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
                    let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
                    let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
                    let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
                    let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
                    let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
                    let out = |c: usize| d.add((c0 + c) * rows + r0);
                    _mm256_storeu_ps(out(0), _mm256_permute2f128_ps::<0x20>(u0, u4));
                    _mm256_storeu_ps(out(1), _mm256_permute2f128_ps::<0x20>(u1, u5));
                    _mm256_storeu_ps(out(2), _mm256_permute2f128_ps::<0x20>(u2, u6));
                    _mm256_storeu_ps(out(3), _mm256_permute2f128_ps::<0x20>(u3, u7));
                    _mm256_storeu_ps(out(4), _mm256_permute2f128_ps::<0x31>(u0, u4));
                    _mm256_storeu_ps(out(5), _mm256_permute2f128_ps::<0x31>(u1, u5));
                    _mm256_storeu_ps(out(6), _mm256_permute2f128_ps::<0x31>(u2, u6));
                    _mm256_storeu_ps(out(7), _mm256_permute2f128_ps::<0x31>(u3, u7));
                }
            }
        }
        super::transpose_block(src, rows, cols, dst, (0, full_rows), (full_cols, cols));
        super::transpose_block(src, rows, cols, dst, (full_rows, rows), (0, cols));
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512;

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
                    let (a_mat, b_mat) = (Mat::strided(&a, m, k, lda), Mat::strided(&b, n, k, ldb));
                    gemm_nt(isa, a_mat, b_mat, &bias, relu, MatMut::strided(&mut c, m, n, ldc));
                    for i in 0..m {
                        let want: Vec<f64> = (0..n)
                            .map(|j| {
                                let z = f64::from(bias[j])
                                    + (0..k)
                                        .map(|p| f64::from(a[i * lda + p]) * f64::from(b[j * ldb + p]))
                                        .sum::<f64>();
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

    /// Operands of a `gemm_nn` case of `[m, k]` by `[k, n]`, padded rows everywhere: `A` stored
    /// row-major or as the transpose of a row-major `[k, m]`, a ReLU mask `h` and a bias.
    struct NnCase {
        a: Vec<f32>,
        b: Vec<f32>,
        h: Vec<f32>,
        bias: Vec<f32>,
        rsa: usize,
        csa: usize,
        ldb: usize,
        ldc: usize,
        ldh: usize,
    }

    impl NnCase {
        fn new((m, n, k): (usize, usize, usize), transposed_a: bool, rng: &mut impl Rng) -> NnCase {
            let (rsa, csa) = if transposed_a { (1, m + 1) } else { (k + 1, 1) };
            let a = random((m + 1) * (k + 1) + 1, rng);
            let (ldb, ldc, ldh) = (n + 2, n + 1, n + 3);
            let b = random(k.max(1) * ldb, rng);
            let h = random(m * ldh, rng);
            let bias = random(n, rng);
            NnCase { a, b, h, bias, rsa, csa, ldb, ldc, ldh }
        }

        /// Every epilogue, named.
        fn epilogues(&self) -> [(&'static str, Epilogue<'_>); 4] {
            [
                ("store", Epilogue::Store),
                ("mask", Epilogue::ReluMask { h: &self.h, ldh: self.ldh }),
                ("bias", Epilogue::Bias { bias: &self.bias, relu: false }),
                ("bias+relu", Epilogue::Bias { bias: &self.bias, relu: true }),
            ]
        }
    }

    #[test]
    fn gemm_nn_matches_naive_on_awkward_shapes() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        for isa in isas() {
            for &(m, n, k) in &[(1, 64, 5), (64, 28, 64), (7, 13, 3), (6, 16, 1), (11, 25, 9), (3, 7, 0)] {
                for transposed_a in [false, true] {
                    let case = NnCase::new((m, n, k), transposed_a, &mut rng);
                    let NnCase { a, b, h, bias, rsa, csa, ldb, ldc, ldh } = &case;
                    let (rsa, csa, ldb, ldc, ldh) = (*rsa, *csa, *ldb, *ldc, *ldh);
                    for (epilogue, (name, ep)) in case.epilogues().into_iter().enumerate() {
                        let mut c = vec![f32::NAN; m * ldc];
                        let a_mat = Mat { data: a, rows: m, cols: k, row_stride: rsa, col_stride: csa };
                        gemm_nn(isa, a_mat, Mat::strided(b, k, n, ldb), ep, MatMut::strided(&mut c, m, n, ldc));
                        for i in 0..m {
                            let want: Vec<f64> = (0..n)
                                .map(|j| {
                                    let s: f64 = (0..k)
                                        .map(|p| f64::from(a[i * rsa + p * csa]) * f64::from(b[p * ldb + j]))
                                        .sum();
                                    match epilogue {
                                        0 => s,
                                        1 => {
                                            if h[i * ldh + j] > 0.0 {
                                                s
                                            } else {
                                                0.0
                                            }
                                        }
                                        2 => s + f64::from(bias[j]),
                                        _ => (s + f64::from(bias[j])).max(0.0),
                                    }
                                })
                                .collect();
                            let what = format!("{isa:?} nn {m}x{n}x{k} t{transposed_a} {name} row {i}");
                            assert_close(&c[i * ldc..i * ldc + n], &want, &what);
                            assert!(c[i * ldc + n..(i + 1) * ldc].iter().all(|x| x.is_nan()), "wrote past n");
                        }
                    }
                }
            }
        }
    }

    /// The AVX-512 `gemm_nn` gives the AVX2 one's bits, on the shapes the networks use and odd
    /// ones (every epilogue, both layouts of `A`); skipped on a CPU without AVX-512F.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx512_gemm_nn_gives_the_avx2_bits() {
        if !avx512::available() || Isa::detect() != Isa::Avx2Fma {
            eprintln!("no AVX-512F here: nothing to compare");
            return;
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(10);
        let shapes = [(64, 64, 64), (64, 28, 64), (64, 64, 5), (1, 64, 28), (7, 13, 3), (13, 100, 17), (6, 16, 1)];
        for (m, n, k) in shapes {
            for transposed_a in [false, true] {
                let case = NnCase::new((m, n, k), transposed_a, &mut rng);
                for (name, ep) in case.epilogues() {
                    let run = |wide: bool| {
                        let mut c = vec![f32::NAN; m * case.ldc];
                        let (rsa, csa) = (case.rsa, case.csa);
                        let a_mat = Mat { data: &case.a, rows: m, cols: k, row_stride: rsa, col_stride: csa };
                        let b_mat = Mat::strided(&case.b, k, n, case.ldb);
                        let c_mat = MatMut::strided(&mut c, m, n, case.ldc);
                        // SAFETY: both features were detected; the shapes fit the slices.
                        unsafe {
                            if wide {
                                avx512::gemm_nn(a_mat, b_mat, ep, c_mat)
                            } else {
                                avx2::gemm_nn(a_mat, b_mat, ep, c_mat)
                            }
                        }
                        c.iter().map(|x| x.to_bits()).collect::<Vec<u32>>()
                    };
                    assert_eq!(run(true), run(false), "{m}x{n}x{k} t{transposed_a} {name}");
                }
            }
        }
    }

    #[test]
    fn transpose_transposes() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for isa in isas() {
            for &(rows, cols) in &[(64, 28), (5, 64), (16, 16), (1, 9), (13, 1), (9, 17)] {
                let src = random(rows * cols, &mut rng);
                let mut dst = vec![f32::NAN; rows * cols];
                transpose(isa, &src, rows, cols, &mut dst);
                for r in 0..rows {
                    for c in 0..cols {
                        assert_eq!(dst[c * rows + r], src[r * cols + c], "{isa:?} {rows}x{cols} at ({r}, {c})");
                    }
                }
            }
        }
    }
}
