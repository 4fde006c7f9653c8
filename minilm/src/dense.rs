//! A dense layer (`x W^T + b`) as a candle custom op, tuned for the few rows of one utterance.
//!
//! Why not candle's matmul: for 12 tokens a BERT layer's matmuls have 12 rows and the forward
//! pass streams all 42 MB of weights once per utterance, so it is bound by memory bandwidth and
//! by how well the kernel keeps the loads sequential. gemm (candle's CPU matmul) repacks or reads
//! the weight through strides and pads 12 rows up to its 16-row micro-kernel. Here the weights
//! are packed once, at load, into panels of 32 output columns (`[panel][k][32]`, 64-byte
//! aligned), so a forward reads each panel front to back exactly once per 12 rows; the micro
//! kernel holds 12 rows x 32 columns of accumulators in AVX-512 registers (AVX2 and portable
//! fallbacks exist). Panels are split between cores with candle's own spin-then-park thread
//! pool, whose wake-up is far cheaper than a blocking one.
//!
//! Results equal a plain fp32 matmul up to summation order (about 1e-7 relative).
//!
//! Why not the training's kernel (`poserefer_method::model::net::fused`): the two products
//! differ in what is costly. Here the weight is fixed, read once per utterance from memory and
//! worth packing once at load, and the rows are few (12 tokens: one 12 x 32 tile). The
//! training's weights change every step (packing them would cost as much as the product),
//! both operands are read through strides (the forward and the weight gradient use the same
//! kernel on transposed views), the rows are many (a batch's objects) and the epilogue is
//! fused (ReLU, dropout mask, gathered bias). A shared micro-kernel would have to give up
//! either the packed, read-once weight stream (the encoder's 2.4 ms p50 is at the core's
//! memory bandwidth) or the strided, pack-free operands (the training's epoch time); each was
//! measured against candle's gemm on its own shapes (docs/PERFORMANCE.md).

use std::ops::Range;

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};

/// Output columns per packed panel: two AVX-512 registers.
const NR: usize = 32;
/// Rows per micro-kernel call: 12 x 2 accumulators + 2 weight registers + 1 broadcast fit the
/// 32 AVX-512 registers.
const MR: usize = 12;

/// One 64-byte-aligned row of a panel.
#[repr(C, align(64))]
#[derive(Clone, Copy, Debug)]
struct Lane([f32; NR]);

/// Which micro-kernel this CPU runs; detected once at load.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Isa {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    Portable,
}

fn detect_isa() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if std::env::var_os("POSEREFER_MINILM_NO_AVX512").is_none()
            && is_x86_feature_detected!("avx512f")
        {
            return Isa::Avx512;
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            return Isa::Avx2;
        }
    }
    Isa::Portable
}

/// A dense layer with packed weights; apply with `x.apply_op1_no_bwd(&dense)`.
#[derive(Debug, Clone)]
pub(crate) struct PackedDense {
    k: usize,
    n: usize,
    /// `n_panels * k` lanes; columns past `n` are zero.
    panels: Vec<Lane>,
    /// `n_panels * NR` long; zero past `n`.
    bias: Vec<f32>,
    isa: Isa,
    /// Apply the exact (erf) GELU to the output, while it is still in cache.
    gelu: bool,
}

/// One application of a [`PackedDense`]: `parallel` splits its panels across candle's thread
/// pool. Worth it only for one utterance on an otherwise idle machine: measured here, p50 drops
/// from 2.7 to 1.7 ms, but p90 rises to 24 ms whenever the other core is busy (each layer waits
/// at a barrier for a descheduled worker), so it is off unless asked for.
#[derive(Debug)]
pub(crate) struct DenseCall<'a> {
    dense: &'a PackedDense,
    parallel: bool,
}

/// Work below this many multiply-adds runs on one thread: waking the pool would cost more.
const PARALLEL_MIN_MACS: usize = 1 << 18;

impl PackedDense {
    /// `weight`: `(n, k)` as stored by PyTorch (`out, in`); `bias`: `(n,)`.
    pub(crate) fn new(weight: &Tensor, bias: &Tensor) -> Result<Self> {
        let (n, k) = weight.dims2()?;
        let w = weight
            .to_dtype(candle_core::DType::F32)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        let b = bias.to_dtype(candle_core::DType::F32)?.to_vec1::<f32>()?;
        if b.len() != n {
            candle_core::bail!("dense: bias has {} entries for {n} outputs", b.len());
        }
        let n_panels = n.div_ceil(NR);
        let mut panels = vec![Lane([0.0; NR]); n_panels * k];
        for (col, row) in w.chunks_exact(k).enumerate() {
            let (p, j) = (col / NR, col % NR);
            for (kk, &v) in row.iter().enumerate() {
                panels[p * k + kk].0[j] = v;
            }
        }
        let mut bias = vec![0.0; n_panels * NR];
        bias[..n].copy_from_slice(&b);
        Ok(Self {
            k,
            n,
            panels,
            bias,
            isa: detect_isa(),
            gelu: false,
        })
    }

    /// The same layer followed by Hugging Face's `gelu` (`0.5 x (1 + erf(x / sqrt 2))`).
    pub(crate) fn with_gelu(mut self) -> Self {
        self.gelu = true;
        self
    }

    pub(crate) fn call(&self, parallel: bool) -> DenseCall<'_> {
        DenseCall {
            dense: self,
            parallel,
        }
    }

    fn n_panels(&self) -> usize {
        self.n.div_ceil(NR)
    }

    /// `out[m, n] = x[m, k] W^T + b`, both row-major.
    fn run(&self, x: &[f32], m: usize, out: &mut [f32], parallel: bool) {
        debug_assert!(x.len() >= m * self.k && out.len() >= m * self.n);
        let n_panels = self.n_panels();
        let out_ptr = SharedOut(out.as_mut_ptr());
        let pool = candle_core::utils::barrier_pool();
        if !parallel
            || pool.n_workers() == 0
            || m * self.k * self.n < PARALLEL_MIN_MACS
            || n_panels < 2
        {
            self.run_panels(x, m, &out_ptr, 0..n_panels);
        } else {
            let threads = pool.n_workers() + 1;
            let per = n_panels.div_ceil(threads);
            pool.execute(|tid| {
                let start = (tid * per).min(n_panels);
                let end = ((tid + 1) * per).min(n_panels);
                self.run_panels(x, m, &out_ptr, start..end);
            });
        }
    }

    /// Computes the columns of `panels` for every row. Threads call it on disjoint ranges.
    fn run_panels(&self, x: &[f32], m: usize, out: &SharedOut, panels: Range<usize>) {
        let k = self.k;
        for p in panels {
            let w = &self.panels[p * k..(p + 1) * k];
            let bias = &self.bias[p * NR..(p + 1) * NR];
            let col0 = p * NR;
            let ncols = (self.n - col0).min(NR);
            let mut r0 = 0;
            while r0 < m {
                let rows = (m - r0).min(MR);
                let xs = &x[r0 * k..(r0 + rows) * k];
                // SAFETY: rows r0..r0+rows and columns col0..col0+ncols lie inside the
                // m x n output; no other thread writes these columns (disjoint panel ranges).
                let o = unsafe { out.0.add(r0 * self.n + col0) };
                // SAFETY: xs holds `rows` rows of k floats, w holds k lanes, bias NR floats,
                // and o has room for `rows` rows of stride n with ncols <= NR valid columns.
                unsafe { self.kernel(xs, rows, w, bias, o, ncols) };
                if self.gelu {
                    for r in 0..rows {
                        // SAFETY: the block just written, inside this thread's columns.
                        let row =
                            unsafe { std::slice::from_raw_parts_mut(o.add(r * self.n), ncols) };
                        gelu_slice(self.isa, row);
                    }
                }
                r0 += rows;
            }
        }
    }

    /// # Safety
    /// `out` must be valid for writes of `rows` rows of `ncols` floats at stride `self.n`.
    unsafe fn kernel(
        &self,
        x: &[f32],
        rows: usize,
        w: &[Lane],
        bias: &[f32],
        out: *mut f32,
        ncols: usize,
    ) {
        let (k, ldo) = (self.k, self.n);
        match self.isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: Avx512 is chosen only when the CPU has AVX-512F; the caller upholds the
            // bounds.
            Isa::Avx512 => unsafe { avx512::dispatch(x, rows, k, w, bias, out, ldo, ncols) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: Avx2 is chosen only when the CPU has AVX2 and FMA.
            Isa::Avx2 => unsafe { avx2::dispatch(x, rows, k, w, bias, out, ldo, ncols) },
            Isa::Portable => {
                for r in 0..rows {
                    let mut acc = [0.0f32; NR];
                    for (kk, lane) in w.iter().enumerate() {
                        let xv = x[r * k + kk];
                        for (a, &wv) in acc.iter_mut().zip(&lane.0) {
                            *a += xv * wv;
                        }
                    }
                    for j in 0..ncols {
                        // SAFETY: within the caller's bounds.
                        unsafe { *out.add(r * ldo + j) = acc[j] + bias[j] };
                    }
                }
            }
        }
    }
}

/// erf as a rational function of x (Eigen's and XLA's float `erf`): branch-free, so a loop of
/// it vectorises, unlike libm's `erff` (which cost 15% of a forward pass). Measured against a
/// double-precision erf on a 1e-4 grid over [-8, 8] (see the test): max abs error 4.2e-7, so
/// GELU's error is below 1e-6 absolute and about one f32 ulp relative where GELU is not tiny.
/// PyTorch's own vectorised CPU erf is a polynomial approximation of the same order.
#[inline(always)]
fn erf(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = -2.726_142_3e-10_f32;
    p = p * x2 + 2.770_681_4e-8;
    p = p * x2 - 2.101_024e-6;
    p = p * x2 - 5.692_506_4e-5;
    p = p * x2 - 7.349_906_3e-4;
    p = p * x2 - 2.954_6e-3;
    p = p * x2 - 1.609_603_3e-2;
    let mut q = -1.456_607_2e-5_f32;
    q = q * x2 - 2.133_740_6e-4;
    q = q * x2 - 1.682_827e-3;
    q = q * x2 - 7.373_329e-3;
    q = q * x2 - 1.426_473_9e-2;
    x * p / q
}

/// GELU with erf (`torch.nn.functional.gelu`, `approximate="none"`), Hugging Face's "gelu".
#[inline(always)]
fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

fn gelu_slice_portable(v: &mut [f32]) {
    for x in v {
        *x = gelu(*x);
    }
}

/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn gelu_slice_avx512(v: &mut [f32]) {
    // The same loop, compiled with AVX-512 enabled so it vectorises 16-wide.
    for x in v {
        *x = gelu(*x);
    }
}

/// # Safety
/// The CPU must have AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn gelu_slice_avx2(v: &mut [f32]) {
    for x in v {
        *x = gelu(*x);
    }
}

fn gelu_slice(isa: Isa, v: &mut [f32]) {
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: Isa::Avx512 is only chosen when the CPU has AVX-512F.
        Isa::Avx512 => unsafe { gelu_slice_avx512(v) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: Isa::Avx2 is only chosen when the CPU has AVX2 and FMA.
        Isa::Avx2 => unsafe { gelu_slice_avx2(v) },
        Isa::Portable => gelu_slice_portable(v),
    }
}

/// The output pointer, shared by the threads of one call (each writes its own columns).
struct SharedOut(*mut f32);
// SAFETY: threads write disjoint column ranges, and the call waits for all of them.
unsafe impl Sync for SharedOut {}
unsafe impl Send for SharedOut {}

impl CustomOp1 for DenseCall<'_> {
    fn name(&self) -> &'static str {
        "packed-dense"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = storage.as_slice::<f32>()?;
        let Some((start, end)) = layout.contiguous_offsets() else {
            candle_core::bail!("packed-dense: input must be contiguous");
        };
        let x = &x[start..end];
        let dims = layout.dims();
        let Some((&k, lead)) = dims.split_last() else {
            candle_core::bail!("packed-dense: scalar input");
        };
        if k != self.dense.k {
            candle_core::bail!(
                "packed-dense: input width {k}, layer expects {}",
                self.dense.k
            );
        }
        let m = x.len() / k;
        let mut out = vec![0.0f32; m * self.dense.n];
        self.dense.run(x, m, &mut out, self.parallel);
        let mut out_dims = lead.to_vec();
        out_dims.push(self.dense.n);
        Ok((CpuStorage::F32(out), Shape::from(out_dims)))
    }
}

/// Generates `dispatch`, which picks the micro-kernel monomorphised for the row count.
macro_rules! dispatch_rows {
    ($kernel:ident, $($r:literal),+) => {
        /// # Safety
        /// CPU features of this module; bounds as [`PackedDense::kernel`].
        #[allow(clippy::too_many_arguments)]
        pub(super) unsafe fn dispatch(
            x: &[f32], rows: usize, k: usize, w: &[Lane], bias: &[f32],
            out: *mut f32, ldo: usize, ncols: usize,
        ) {
            let mut r0 = 0;
            while r0 < rows {
                let rem = rows - r0;
                let xp = x[r0 * k..].as_ptr();
                // SAFETY: forwarded from the caller.
                let op = unsafe { out.add(r0 * ldo) };
                let done = match rem {
                    $(
                        $r => {
                            // SAFETY: forwarded from the caller.
                            unsafe { $kernel::<$r>(xp, k, w.as_ptr().cast(), bias.as_ptr(), op, ldo, ncols) };
                            $r
                        }
                    )+
                    _ => {
                        let r = MAX_ROWS;
                        // SAFETY: forwarded from the caller.
                        unsafe { $kernel::<MAX_ROWS>(xp, k, w.as_ptr().cast(), bias.as_ptr(), op, ldo, ncols) };
                        r
                    }
                };
                r0 += done;
            }
        }
    };
}

#[cfg(target_arch = "x86_64")]
#[allow(
    clippy::needless_range_loop,
    reason = "indexed loops over const-size accumulator arrays unroll into registers"
)]
mod avx512 {
    use super::{Lane, MR, NR};
    use std::arch::x86_64::*;

    const MAX_ROWS: usize = MR;

    /// `R` rows x 32 columns: acc[r] += x[r, kk] * w[kk, 0..32] over kk, then + bias.
    ///
    /// # Safety
    /// AVX-512F; `x` valid for R rows of k, `w` for k 64-byte-aligned lanes of NR floats,
    /// `bias` for NR floats, `out` for writes of R rows of `ncols` at stride `ldo`.
    #[target_feature(enable = "avx512f")]
    unsafe fn kernel<const R: usize>(
        x: *const f32,
        k: usize,
        w: *const f32,
        bias: *const f32,
        out: *mut f32,
        ldo: usize,
        ncols: usize,
    ) {
        const { assert!(NR == 32) };
        unsafe {
            let mut a0 = [_mm512_setzero_ps(); R];
            let mut a1 = [_mm512_setzero_ps(); R];
            for kk in 0..k {
                let w0 = _mm512_load_ps(w.add(kk * NR));
                let w1 = _mm512_load_ps(w.add(kk * NR + 16));
                for r in 0..R {
                    let xv = _mm512_set1_ps(*x.add(r * k + kk));
                    a0[r] = _mm512_fmadd_ps(xv, w0, a0[r]);
                    a1[r] = _mm512_fmadd_ps(xv, w1, a1[r]);
                }
            }
            let b0 = _mm512_loadu_ps(bias);
            let b1 = _mm512_loadu_ps(bias.add(16));
            if ncols == NR {
                for r in 0..R {
                    let o = out.add(r * ldo);
                    _mm512_storeu_ps(o, _mm512_add_ps(a0[r], b0));
                    _mm512_storeu_ps(o.add(16), _mm512_add_ps(a1[r], b1));
                }
            } else {
                let m0: __mmask16 = if ncols >= 16 {
                    0xffff
                } else {
                    (1u16 << ncols) - 1
                };
                let m1: __mmask16 = if ncols <= 16 {
                    0
                } else {
                    ((1u32 << (ncols - 16)) - 1) as u16
                };
                for r in 0..R {
                    let o = out.add(r * ldo);
                    _mm512_mask_storeu_ps(o, m0, _mm512_add_ps(a0[r], b0));
                    _mm512_mask_storeu_ps(o.add(16), m1, _mm512_add_ps(a1[r], b1));
                }
            }
        }
    }

    const _: () = assert!(std::mem::align_of::<Lane>() == 64);

    dispatch_rows!(kernel, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12);
}

#[cfg(target_arch = "x86_64")]
#[allow(
    clippy::needless_range_loop,
    reason = "indexed loops over const-size accumulator arrays unroll into registers"
)]
mod avx2 {
    use super::{Lane, NR};
    use std::arch::x86_64::*;

    const MAX_ROWS: usize = 3;

    /// `R` rows x 32 columns with four 8-wide accumulators per row.
    ///
    /// # Safety
    /// AVX2 + FMA; bounds as in the AVX-512 kernel.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn kernel<const R: usize>(
        x: *const f32,
        k: usize,
        w: *const f32,
        bias: *const f32,
        out: *mut f32,
        ldo: usize,
        ncols: usize,
    ) {
        unsafe {
            let mut acc = [[_mm256_setzero_ps(); 4]; R];
            for kk in 0..k {
                let wp = w.add(kk * NR);
                let wv = [
                    _mm256_load_ps(wp),
                    _mm256_load_ps(wp.add(8)),
                    _mm256_load_ps(wp.add(16)),
                    _mm256_load_ps(wp.add(24)),
                ];
                for r in 0..R {
                    let xv = _mm256_set1_ps(*x.add(r * k + kk));
                    for c in 0..4 {
                        acc[r][c] = _mm256_fmadd_ps(xv, wv[c], acc[r][c]);
                    }
                }
            }
            for r in 0..R {
                let mut row = [0.0f32; NR];
                for c in 0..4 {
                    let b = _mm256_loadu_ps(bias.add(c * 8));
                    _mm256_storeu_ps(row.as_mut_ptr().add(c * 8), _mm256_add_ps(acc[r][c], b));
                }
                std::ptr::copy_nonoverlapping(row.as_ptr(), out.add(r * ldo), ncols);
            }
        }
    }

    const _: () = assert!(std::mem::align_of::<Lane>() == 64);

    dispatch_rows!(kernel, 1, 2, 3);
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use candle_core::{Device, Tensor};

    /// erf in double precision: Taylor series near 0, continued fraction for erfc beyond.
    fn erf_reference(x: f64) -> f64 {
        if x.abs() < 2.5 {
            let (mut sum, mut term, x2) = (x, x, x * x);
            for n in 1..200 {
                term *= -x2 / f64::from(n);
                sum += term / f64::from(2 * n + 1);
            }
            sum * 2.0 / std::f64::consts::PI.sqrt()
        } else {
            let ax = x.abs();
            let mut f = 0.0f64;
            for n in (1..200).rev() {
                f = (f64::from(n) / 2.0) / (ax + f);
            }
            let erfc = (-ax * ax).exp() / std::f64::consts::PI.sqrt() / (ax + f);
            x.signum() * (1.0 - erfc)
        }
    }

    #[test]
    fn erf_is_accurate_and_gelu_vectorised_equals_scalar() {
        let mut worst = 0f64;
        let xs: Vec<f32> = (-80_000..80_000).map(|i| i as f32 * 1e-4).collect();
        for &x in &xs {
            worst = worst.max((f64::from(erf(x)) - erf_reference(f64::from(x))).abs());
        }
        assert!(worst < 5e-7, "erf max abs error {worst:e}");
        assert_eq!(erf(0.0), 0.0);
        assert!((gelu(1.0) - 0.841_344_7).abs() < 1e-6);
        let mut v = xs.clone();
        gelu_slice(detect_isa(), &mut v);
        for (g, &x) in v.iter().zip(&xs) {
            assert!((g - gelu(x)).abs() <= 1e-6 * (1.0 + g.abs()), "{x}");
        }
    }

    /// Every ISA on this CPU, with row counts across the kernel's blocking and a column count
    /// that leaves a partial panel, against candle's matmul.
    #[test]
    fn packed_dense_matches_matmul() {
        let dev = Device::Cpu;
        for (m, k, n) in [
            (1, 8, 32),
            (12, 384, 1152),
            (13, 40, 50),
            (37, 64, 70),
            (5, 3, 17),
        ] {
            let x = Tensor::randn(0f32, 1.0, (m, k), &dev).unwrap();
            let w = Tensor::randn(0f32, 1.0, (n, k), &dev).unwrap();
            let b = Tensor::randn(0f32, 1.0, n, &dev).unwrap();
            let want = x
                .matmul(&w.t().unwrap())
                .unwrap()
                .broadcast_add(&b)
                .unwrap();
            let want = want.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let mut dense = PackedDense::new(&w, &b).unwrap();
            let mut isas = vec![Isa::Portable];
            #[cfg(target_arch = "x86_64")]
            {
                if is_x86_feature_detected!("avx512f") {
                    isas.push(Isa::Avx512);
                }
                if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                    isas.push(Isa::Avx2);
                }
            }
            for isa in isas {
                dense.isa = isa;
                let got = x.apply_op1_no_bwd(&dense.call(m > 12)).unwrap();
                assert_eq!(got.dims(), &[m, n]);
                let got = got.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                for (g, w) in got.iter().zip(&want) {
                    assert!(
                        (g - w).abs() <= 1e-4 * (1.0 + w.abs()),
                        "{isa:?} {m}x{k}x{n}: {g} vs {w}"
                    );
                }
            }
        }
    }
}
