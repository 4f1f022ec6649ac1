//! The AVX-512 [`super::gemm_nn`]: 16 lanes a vector and 32 registers, so a block of 6 rows
//! by 64 columns stays in registers. Element `(i, j)` is the AVX2 kernel's chain, `acc =
//! fma(a[i, p], b[p, j], acc)` for p = 0, 1, .., from 0, then the same epilogue: the same
//! bits on a CPU with either path. Every function requires `avx512f` and checked bounds.

use std::arch::x86_64::*;

use super::avx2::{NnCtx, NnEpilogue};
use super::{Mat, MatMut};

/// Whether this CPU has AVX-512F (cached by `std`).
pub(super) fn available() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
}

/// See [`super::gemm_nn`]; the shapes and bounds must have been checked.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn gemm_nn(a: Mat<'_>, b: Mat<'_>, epilogue: super::Epilogue<'_>, c: MatMut<'_>) {
    let (m, n) = (a.rows, b.cols);
    let ctx = NnCtx::new(&a, &b, epilogue, &c);
    let (rsa, ldc) = (ctx.rsa, ctx.ldc);
    let (a, b, c) = (a.data.as_ptr(), b.data.as_ptr(), c.data.as_mut_ptr());
    let mut i = 0;
    // SAFETY (all calls): rows i..i+MR < m are in bounds (checked by the caller).
    unsafe {
        while i + 6 <= m {
            rows::<6>(&ctx, n, a.add(i * rsa), b, i, c.add(i * ldc));
            i += 6;
        }
        let (a, c) = (a.add(i * rsa), c.add(i * ldc));
        match m - i {
            5 => rows::<5>(&ctx, n, a, b, i, c),
            4 => rows::<4>(&ctx, n, a, b, i, c),
            3 => rows::<3>(&ctx, n, a, b, i, c),
            2 => rows::<2>(&ctx, n, a, b, i, c),
            1 => rows::<1>(&ctx, n, a, b, i, c),
            _ => {}
        }
    }
}

/// `MR` rows of `C` from row `i`: 64 columns at a time, then 48, 32 or 16, then a masked rest.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn rows<const MR: usize>(ctx: &NnCtx, n: usize, a: *const f32, b: *const f32, i: usize, c: *mut f32) {
    let mut j = 0;
    // SAFETY: columns j..j+16*NV <= n, or the masked columns j..n.
    unsafe {
        while j + 64 <= n {
            block::<MR, 4, false>(ctx, a, b.add(j), i, j, 16, c.add(j));
            j += 64;
        }
        match (n - j) / 16 {
            3 => block::<MR, 3, false>(ctx, a, b.add(j), i, j, 16, c.add(j)),
            2 => block::<MR, 2, false>(ctx, a, b.add(j), i, j, 16, c.add(j)),
            1 => block::<MR, 1, false>(ctx, a, b.add(j), i, j, 16, c.add(j)),
            _ => {}
        }
        j += (n - j) / 16 * 16;
        if j < n {
            block::<MR, 1, true>(ctx, a, b.add(j), i, j, n - j, c.add(j));
        }
    }
}

/// `C[0..MR, 0..16*NV] = epilogue(A[0..MR, :] B[:, 0..16*NV])`, one broadcast of `A` and
/// `NV` loads of `B` per step of `k`. With `MASKED`, only the first `lanes` (< 16) columns
/// exist.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn block<const MR: usize, const NV: usize, const MASKED: bool>(
    ctx: &NnCtx,
    a: *const f32,
    b: *const f32,
    i: usize,
    j: usize,
    lanes: usize,
    c: *mut f32,
) {
    let cmask: __mmask16 = if MASKED { (1u16 << lanes) - 1 } else { u16::MAX };
    // SAFETY: p < k, rows < MR, and columns within the block (masked past `lanes`).
    let load =
        |ptr: *const f32| unsafe { if MASKED { _mm512_maskz_loadu_ps(cmask, ptr) } else { _mm512_loadu_ps(ptr) } };
    let mut acc = [[_mm512_setzero_ps(); NV]; MR];
    // SAFETY: as above.
    unsafe {
        for p in 0..ctx.k {
            let b_row = b.add(p * ctx.ldb);
            let mut bv = [_mm512_setzero_ps(); NV];
            for (v, b_v) in bv.iter_mut().enumerate() {
                *b_v = load(b_row.add(16 * v));
            }
            for (r, acc_r) in acc.iter_mut().enumerate() {
                let av = _mm512_set1_ps(*a.add(r * ctx.rsa + p * ctx.csa));
                for (acc_rv, b_v) in acc_r.iter_mut().zip(&bv) {
                    *acc_rv = _mm512_fmadd_ps(av, *b_v, *acc_rv);
                }
            }
        }
        for (r, acc_r) in acc.iter().enumerate() {
            let c_row = c.add(r * ctx.ldc);
            for (v, &acc_rv) in acc_r.iter().enumerate() {
                let out = match ctx.epilogue {
                    NnEpilogue::Store => acc_rv,
                    NnEpilogue::ReluMask(h, ldh) => {
                        let hv = load(h.add((i + r) * ldh + j + 16 * v));
                        _mm512_maskz_mov_ps(_mm512_cmp_ps_mask::<_CMP_GT_OQ>(hv, _mm512_setzero_ps()), acc_rv)
                    }
                    NnEpilogue::Bias(bias, relu) => {
                        let z = _mm512_add_ps(acc_rv, load(bias.add(j + 16 * v)));
                        if relu { _mm512_max_ps(z, _mm512_setzero_ps()) } else { z }
                    }
                };
                if MASKED {
                    _mm512_mask_storeu_ps(c_row, cmask, out);
                } else {
                    _mm512_storeu_ps(c_row.add(16 * v), out);
                }
            }
        }
    }
}
