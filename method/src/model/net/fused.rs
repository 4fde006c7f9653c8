//! Fused layers for the pathways, as candle custom ops with hand-written backward passes.
//!
//! Built from candle's own ops, a hidden layer is a matmul, a bias add, a ReLU and a dropout
//! multiply, each allocating and sweeping a `rows x 128` tensor, and as many again backward;
//! at these sizes that cost more than the products themselves. Here a layer is one op:
//! [`Linear`] computes `act(x W^T + a[idx(r)]) * mask` in one pass over its output (`a` is the
//! bias, or a per-category table with the bias folded in, gathered per row), and its backward
//! computes the gradients of `x`, `W` and `a` from the output alone (the output is positive
//! exactly where the ReLU passed and dropout kept, and there the derivative is the mask's
//! value). [`PairSum`] is the text pathway's first layer after its per-sample and per-category
//! parts: `relu(u[r / n] + c[idx(r)]) * mask`. The products use one register-blocked kernel
//! (AVX-512 where the CPU has it, a portable loop otherwise), single-threaded and in a fixed
//! order, so results are the same bits for the same inputs. They equal candle's unfused layers up
//! to summation order (about 1e-6 relative; the tests check the gradients against candle's
//! autograd).
//!
//! The text encoder has an AVX-512 kernel of its own (`poserefer_minilm::dense`), on purpose:
//! its weights are fixed and packed once at load into panels it streams once per utterance,
//! while here the weights change every step and both operands are strided views (no packing
//! pays off), with a fused epilogue; see that module for the measured trade.

use std::sync::Arc;

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Device, Layout, Result, Shape, Tensor};

/// What follows the affine part of a layer.
#[derive(Debug, Clone, Default)]
pub(crate) struct Epilogue {
    pub relu: bool,
    pub mask: Option<Arc<Mask>>,
}

/// An inverted-dropout mask kept as its random words: element `i` is dropped (factor 0) when
/// `words[i] < threshold`, else scaled by `keep` (see `Rng64::dropout_values`, the same rule).
#[derive(Debug, Clone)]
pub(crate) struct Mask {
    pub words: Vec<u16>,
    pub threshold: u32,
    pub keep: f32,
}

impl Mask {
    fn len(&self) -> usize {
        self.words.len()
    }

    fn factor(&self, w: u16) -> f32 {
        if u32::from(w) < self.threshold {
            0.0
        } else {
            self.keep
        }
    }

    /// The factors as floats (what candle's unfused layers multiply by).
    pub fn factors(&self) -> Vec<f32> {
        self.words.iter().map(|&w| self.factor(w)).collect()
    }
}

/// `act(x W^T + a[idx(r)]) * mask`: `x: [R, K]`, `w: [N, K]`, `a: [A, N]`; row `r` adds row
/// `idx[r]` of `a` (row 0, the bias, when there is no index).
#[derive(Debug, Clone)]
pub(crate) struct Linear {
    pub idx: Option<Arc<Vec<u32>>>,
    pub epi: Epilogue,
    /// `W^T` (`[K, N]`) when the layer keeps it (a frozen model): not transposed again.
    pub transposed: Option<Arc<Vec<f32>>>,
}

/// `act(u[r / per] + c[idx(r)]) * mask`: `u: [B, N]`, `c: [A, N]`, output `[B * per, N]`.
#[derive(Debug, Clone)]
pub(crate) struct PairSum {
    pub per: usize,
    pub idx: Option<Arc<Vec<u32>>>,
    pub epi: Epilogue,
}

fn slice<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    let v = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => candle_core::bail!("fused op: input is not contiguous"),
    }
}

/// Runs `f` on a tensor's contiguous f32 data.
fn with_data<T>(t: &Tensor, f: impl FnOnce(&[f32]) -> Result<T>) -> Result<T> {
    let t = t.contiguous()?;
    let (s, l) = t.storage_and_layout();
    match &*s {
        candle_core::Storage::Cpu(c) => f(slice(c, l)?),
        _ => candle_core::bail!("fused op: CPU tensors only"),
    }
}

fn row_of(idx: &Option<Arc<Vec<u32>>>, r: usize) -> usize {
    idx.as_ref().map_or(0, |i| i[r] as usize)
}

fn check_idx(idx: &Option<Arc<Vec<u32>>>, rows: usize, a_rows: usize) -> Result<()> {
    match idx {
        Some(i) => {
            if i.len() != rows {
                candle_core::bail!("fused op: {} indices for {rows} rows", i.len());
            }
            if let Some(&bad) = i.iter().find(|&&v| v as usize >= a_rows) {
                candle_core::bail!("fused op: index {bad} out of range for {a_rows} rows");
            }
        }
        None if a_rows == 0 => candle_core::bail!("fused op: empty addend"),
        None => {}
    }
    Ok(())
}

impl Epilogue {
    fn check(&self, len: usize) -> Result<()> {
        match &self.mask {
            Some(m) if m.len() != len => {
                candle_core::bail!("fused op: mask of {} for {len} outputs", m.len())
            }
            _ => Ok(()),
        }
    }

    /// Applies the epilogue to `out`, whose element `i` is element `offset + i` of the layer.
    fn apply_at(&self, out: &mut [f32], offset: usize) {
        match (&self.mask, self.relu) {
            (Some(m), relu) => {
                let words = &m.words[offset..offset + out.len()];
                let (threshold, keep) = (m.threshold, m.keep);
                if relu {
                    for (o, &w) in out.iter_mut().zip(words) {
                        let f = if u32::from(w) < threshold { 0.0 } else { keep };
                        *o = o.max(0.0) * f;
                    }
                } else {
                    for (o, &w) in out.iter_mut().zip(words) {
                        *o *= if u32::from(w) < threshold { 0.0 } else { keep };
                    }
                }
            }
            (None, true) => out.iter_mut().for_each(|o| *o = o.max(0.0)),
            (None, false) => {}
        }
    }

    /// The gradient before the epilogue, from the output and the gradient after it.
    fn grad(&self, res: &[f32], g: &[f32]) -> Vec<f32> {
        let mut out = g.to_vec();
        match (&self.mask, self.relu) {
            // The output is positive exactly where the ReLU passed and dropout kept.
            (Some(m), true) => {
                let keep = m.keep;
                for (o, &r) in out.iter_mut().zip(res) {
                    *o *= if r > 0.0 { keep } else { 0.0 };
                }
            }
            (Some(m), false) => out
                .iter_mut()
                .zip(&m.words)
                .for_each(|(o, &w)| *o *= m.factor(w)),
            (None, true) => {
                for (o, &r) in out.iter_mut().zip(res) {
                    *o = if r > 0.0 { *o } else { 0.0 };
                }
            }
            (None, false) => {}
        }
        out
    }
}

/// Sums rows of `g: [R, n]` into `[a_rows, n]` by index.
fn scatter_rows(g: &[f32], n: usize, idx: &Option<Arc<Vec<u32>>>, a_rows: usize) -> Vec<f32> {
    let mut out = vec![0f32; a_rows * n];
    for (r, row) in g.chunks_exact(n).enumerate() {
        let a = row_of(idx, r);
        out[a * n..(a + 1) * n]
            .iter_mut()
            .zip(row)
            .for_each(|(o, &v)| *o += v);
    }
    out
}

fn tensor(v: Vec<f32>, shape: (usize, usize)) -> Result<Tensor> {
    Tensor::from_vec(v, shape, &Device::Cpu)
}

impl CustomOp3 for Linear {
    fn name(&self) -> &'static str {
        "poserefer-linear"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (rows, k) = l1.shape().dims2()?;
        let (n, k2) = l2.shape().dims2()?;
        let (a_rows, n2) = l3.shape().dims2()?;
        if k != k2 || n != n2 {
            candle_core::bail!("linear: x {rows}x{k}, w {n}x{k2}, a {a_rows}x{n2}");
        }
        check_idx(&self.idx, rows, a_rows)?;
        self.epi.check(rows * n)?;
        let (x, w, a) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let mut out = vec![0f32; rows * n];
        let made;
        let wt: &[f32] = match &self.transposed {
            Some(t) if t.len() == n * k => t,
            _ => {
                made = transpose(w, n, k);
                &made
            }
        };
        let init = Init {
            rows: a,
            idx: self.idx.as_deref().map(Vec::as_slice),
        };
        gemm_epi(
            rows,
            n,
            k,
            x,
            k,
            1,
            wt,
            &mut out,
            Some(init),
            Some(&self.epi),
        );
        Ok((CpuStorage::F32(out), Shape::from((rows, n))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        a: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (rows, k) = x.dims2()?;
        let (n, _) = w.dims2()?;
        let a_rows = a.dim(0)?;
        let gz = with_data(res, |r| with_data(grad, |g| Ok(self.epi.grad(r, g))))?;
        let dx = if x.track_op() {
            let mut dx = vec![0f32; rows * k];
            with_data(w, |w| {
                gemm(rows, k, n, &gz, n, 1, w, &mut dx);
                Ok(())
            })?;
            Some(tensor(dx, (rows, k))?)
        } else {
            None
        };
        let dw = if w.track_op() {
            let mut dw = vec![0f32; n * k];
            with_data(x, |x| {
                if k % NR != 0 && n % NR == 0 {
                    // Narrow inputs (the 6 affordance features): dW^T = x^T gz has the wide
                    // side as its columns, which the kernel is fast at.
                    let mut dwt = vec![0f32; k * n];
                    gemm(k, n, rows, x, 1, k, &gz, &mut dwt);
                    dw = transpose(&dwt, k, n);
                } else {
                    // dW = gz^T x: the rows of gz^T are gz's columns (row stride 1, inner
                    // stride n).
                    gemm(n, k, rows, &gz, 1, n, x, &mut dw);
                }
                Ok(())
            })?;
            Some(tensor(dw, (n, k))?)
        } else {
            None
        };
        let da = if a.track_op() {
            Some(tensor(
                scatter_rows(&gz, n, &self.idx, a_rows),
                (a_rows, n),
            )?)
        } else {
            None
        };
        Ok((dx, dw, da))
    }
}

impl CustomOp2 for PairSum {
    fn name(&self) -> &'static str {
        "poserefer-pair-sum"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (b, n) = l1.shape().dims2()?;
        let (a_rows, n2) = l2.shape().dims2()?;
        if n != n2 || self.per == 0 {
            candle_core::bail!("pair sum: u {b}x{n}, c {a_rows}x{n2}, per {}", self.per);
        }
        let rows = b * self.per;
        check_idx(&self.idx, rows, a_rows)?;
        self.epi.check(rows * n)?;
        let (u, c) = (slice(s1, l1)?, slice(s2, l2)?);
        let mut out = vec![0f32; rows * n];
        for (r, o) in out.chunks_exact_mut(n).enumerate() {
            let ur = r / self.per;
            let cr = row_of(&self.idx, r);
            o.iter_mut()
                .zip(&u[ur * n..(ur + 1) * n])
                .zip(&c[cr * n..(cr + 1) * n])
                .for_each(|((o, &u), &c)| *o = u + c);
            self.epi.apply_at(o, r * n);
        }
        Ok((CpuStorage::F32(out), Shape::from((rows, n))))
    }

    fn bwd(
        &self,
        u: &Tensor,
        c: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (b, n) = u.dims2()?;
        let a_rows = c.dim(0)?;
        let gz = with_data(res, |r| with_data(grad, |g| Ok(self.epi.grad(r, g))))?;
        let du = if u.track_op() {
            let mut du = vec![0f32; b * n];
            for (r, row) in gz.chunks_exact(n).enumerate() {
                let s = r / self.per;
                du[s * n..(s + 1) * n]
                    .iter_mut()
                    .zip(row)
                    .for_each(|(o, &v)| *o += v);
            }
            Some(tensor(du, (b, n))?)
        } else {
            None
        };
        let dc = if c.track_op() {
            Some(tensor(
                scatter_rows(&gz, n, &self.idx, a_rows),
                (a_rows, n),
            )?)
        } else {
            None
        };
        Ok((du, dc))
    }
}

/// `[rows, cols]` -> `[cols, rows]`, in 16 x 16 tiles so both sides stay in cache lines.
pub(crate) fn transpose(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    const T: usize = 16;
    let mut t = vec![0f32; rows * cols];
    for i0 in (0..rows).step_by(T) {
        for j0 in (0..cols).step_by(T) {
            for i in i0..(i0 + T).min(rows) {
                for j in j0..(j0 + T).min(cols) {
                    t[j * rows + i] = w[i * cols + j];
                }
            }
        }
    }
    t
}

/// `c[m, n] += A b`, where `A[i, p] = a[i * rs + p * cs]` and `b` is `[k, n]` row-major.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    rs: usize,
    cs: usize,
    b: &[f32],
    c: &mut [f32],
) {
    gemm_epi(m, n, k, a, rs, cs, b, c, None, None);
}

/// Where a product's accumulators start: row `idx[i]` (or row 0) of `rows`, instead of `c`.
#[derive(Clone, Copy)]
struct Init<'a> {
    rows: &'a [f32],
    idx: Option<&'a [u32]>,
}

impl Init<'_> {
    fn row(&self, i: usize) -> usize {
        self.idx.map_or(0, |x| x[i] as usize)
    }
}

/// [`gemm`] from `init` (when given; `c` is then only written), then the epilogue on each
/// element of `c` (applied as the result is stored).
#[allow(clippy::too_many_arguments)]
fn gemm_epi(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    rs: usize,
    cs: usize,
    b: &[f32],
    c: &mut [f32],
    init: Option<Init<'_>>,
    epi: Option<&Epilogue>,
) {
    assert!(c.len() >= m * n && b.len() >= k * n);
    if let Some(init) = init {
        let rows = init.rows.len() / n.max(1);
        assert!((0..m).all(|i| init.row(i) < rows));
    }
    if let Some(Epilogue { mask: Some(mk), .. }) = epi {
        assert!(mk.len() >= m * n);
    }
    let epi = epi.filter(|e| e.relu || e.mask.is_some());
    if m == 0 || n == 0 {
        return;
    }
    assert!(k == 0 || a.len() > (m - 1) * rs + (k - 1) * cs);
    let mut col0 = 0;
    #[cfg(target_arch = "x86_64")]
    if avx512() && k > 0 {
        let full = n / NR * NR;
        // SAFETY: the CPU has AVX-512F (checked); the asserts above bound every access.
        unsafe { avx512::gemm(m, n, k, a, rs, cs, b, c, full, init, epi) };
        col0 = full;
    }
    if col0 < n {
        if let Some(init) = init {
            for i in 0..m {
                let r = init.row(i);
                c[i * n + col0..(i + 1) * n].copy_from_slice(&init.rows[r * n + col0..(r + 1) * n]);
            }
        }
        if k > 0 {
            gemm_portable(m, n, k, a, rs, cs, b, c, col0);
        }
        if let Some(e) = epi {
            for i in 0..m {
                e.apply_at(&mut c[i * n + col0..(i + 1) * n], i * n + col0);
            }
        }
    }
}

/// Output columns per AVX-512 block (four registers).
const NR: usize = 64;

#[cfg(target_arch = "x86_64")]
fn avx512() -> bool {
    use std::sync::OnceLock;
    static HAS: OnceLock<bool> = OnceLock::new();
    *HAS.get_or_init(|| {
        std::env::var_os("POSEREFER_TRAIN_NO_AVX512").is_none()
            && is_x86_feature_detected!("avx512f")
    })
}

/// Columns `col0..n` of [`gemm`], portably.
#[allow(clippy::too_many_arguments)]
fn gemm_portable(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    rs: usize,
    cs: usize,
    b: &[f32],
    c: &mut [f32],
    col0: usize,
) {
    let w = n - col0;
    if w == 1 && cs == 1 {
        // A matrix-vector product: eight partial sums per row so the loop vectorises.
        let bcol: Vec<f32> = (0..k).map(|p| b[p * n + col0]).collect();
        for i in 0..m {
            let row = &a[i * rs..i * rs + k];
            let mut acc = [0f32; 8];
            let mut chunks = row.chunks_exact(8);
            let mut bchunks = bcol.chunks_exact(8);
            for (x, y) in (&mut chunks).zip(&mut bchunks) {
                for l in 0..8 {
                    acc[l] += x[l] * y[l];
                }
            }
            let mut s = acc.iter().sum::<f32>();
            for (x, y) in chunks.remainder().iter().zip(bchunks.remainder()) {
                s += x * y;
            }
            c[i * n + col0] += s;
        }
        return;
    }
    for i in 0..m {
        let crow = &mut c[i * n + col0..i * n + n];
        for p in 0..k {
            let av = a[i * rs + p * cs];
            let brow = &b[p * n + col0..p * n + n];
            crow.iter_mut().zip(brow).for_each(|(c, &b)| *c += av * b);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use super::{Epilogue, Init, NR};

    /// Rows per micro-kernel: 6 x 4 accumulators, 4 loads of `b` and a broadcast of `a` fit
    /// the 32 registers.
    const MR: usize = 6;

    /// Columns `0..full` (a multiple of [`NR`]) of [`super::gemm`].
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn gemm(
        m: usize,
        n: usize,
        k: usize,
        a: &[f32],
        rs: usize,
        cs: usize,
        b: &[f32],
        c: &mut [f32],
        full: usize,
        init: Option<Init<'_>>,
        epi: Option<&Epilogue>,
    ) {
        let (ap, bp, cp) = (a.as_ptr(), b.as_ptr(), c.as_mut_ptr());
        let (init_rows, init_idx) = match init {
            Some(Init { rows, idx }) => {
                (rows.as_ptr(), idx.map_or(std::ptr::null(), <[u32]>::as_ptr))
            }
            None => (std::ptr::null(), std::ptr::null()),
        };
        // The epilogue as the kernel applies it: ReLU, and the mask's words beside `c`.
        let relu = epi.is_some_and(|e| e.relu);
        let mask = epi.and_then(|e| e.mask.as_deref());
        let (wp, threshold, keep) = match mask {
            Some(m) => (m.words.as_ptr(), m.threshold, m.keep),
            None => (std::ptr::null(), 0, 1.0),
        };
        let e = Epi {
            relu,
            words: wp,
            threshold,
            keep,
            init_rows,
            init_idx,
        };
        let mut j = 0;
        while j < full {
            let mut i = 0;
            while i + MR <= m {
                // SAFETY: rows i..i+MR and columns j..j+NR are inside a, b and c.
                unsafe { block::<MR>(k, ap.add(i * rs), rs, cs, bp.add(j), n, cp, i, j, &e) };
                i += MR;
            }
            // SAFETY: as above, for the remaining rows.
            unsafe {
                match m - i {
                    0 => {}
                    1 => block::<1>(k, ap.add(i * rs), rs, cs, bp.add(j), n, cp, i, j, &e),
                    2 => block::<2>(k, ap.add(i * rs), rs, cs, bp.add(j), n, cp, i, j, &e),
                    3 => block::<3>(k, ap.add(i * rs), rs, cs, bp.add(j), n, cp, i, j, &e),
                    4 => block::<4>(k, ap.add(i * rs), rs, cs, bp.add(j), n, cp, i, j, &e),
                    _ => block::<5>(k, ap.add(i * rs), rs, cs, bp.add(j), n, cp, i, j, &e),
                }
            }
            j += NR;
        }
    }

    /// The start and the epilogue in raw form: `init_rows` is null to start from `c`,
    /// `init_idx` null for row 0; `words` is null without dropout.
    struct Epi {
        relu: bool,
        words: *const u16,
        threshold: u32,
        keep: f32,
        init_rows: *const f32,
        init_idx: *const u32,
    }

    /// `R` rows by 64 columns from row `i0`, column `j0` of `c`: `c = start + A b`,
    /// accumulating over `k` in registers, then the epilogue as the block is stored.
    #[target_feature(enable = "avx512f")]
    #[inline]
    #[allow(clippy::too_many_arguments)]
    unsafe fn block<const R: usize>(
        k: usize,
        a: *const f32,
        rs: usize,
        cs: usize,
        b: *const f32,
        ldb: usize,
        c0: *mut f32,
        i0: usize,
        j0: usize,
        e: &Epi,
    ) {
        // SAFETY: the caller guarantees R rows of a (stride rs, k entries at stride cs), k rows
        // of 64 floats of b at stride ldb, R rows of 64 floats of c at stride ldb from `off`,
        // and (when not null) mask words laid out as c.
        unsafe {
            let off = i0 * ldb + j0;
            let c = c0.add(off);
            let mut acc = [[_mm512_setzero_ps(); 4]; R];
            for (r, row) in acc.iter_mut().enumerate() {
                let src = if e.init_rows.is_null() {
                    c.add(r * ldb)
                } else {
                    let a = if e.init_idx.is_null() {
                        0
                    } else {
                        *e.init_idx.add(i0 + r) as usize
                    };
                    e.init_rows.add(a * ldb + j0)
                };
                for (v, x) in row.iter_mut().enumerate() {
                    *x = _mm512_loadu_ps(src.add(v * 16));
                }
            }
            for p in 0..k {
                let bp = b.add(p * ldb);
                let b0 = _mm512_loadu_ps(bp);
                let b1 = _mm512_loadu_ps(bp.add(16));
                let b2 = _mm512_loadu_ps(bp.add(32));
                let b3 = _mm512_loadu_ps(bp.add(48));
                for (r, row) in acc.iter_mut().enumerate() {
                    let av = _mm512_set1_ps(*a.add(r * rs + p * cs));
                    row[0] = _mm512_fmadd_ps(av, b0, row[0]);
                    row[1] = _mm512_fmadd_ps(av, b1, row[1]);
                    row[2] = _mm512_fmadd_ps(av, b2, row[2]);
                    row[3] = _mm512_fmadd_ps(av, b3, row[3]);
                }
            }
            let zero = _mm512_setzero_ps();
            let keep = _mm512_set1_ps(e.keep);
            let threshold = _mm512_set1_epi32(e.threshold as i32);
            for (r, row) in acc.iter().enumerate() {
                for (v, x) in row.iter().enumerate() {
                    let mut x = *x;
                    if e.relu {
                        x = _mm512_max_ps(x, zero);
                    }
                    let at = r * ldb + v * 16;
                    if !e.words.is_null() {
                        let w = _mm256_loadu_si256(e.words.add(off + at).cast());
                        let kept = _mm512_cmpge_epu32_mask(_mm512_cvtepu16_epi32(w), threshold);
                        x = _mm512_maskz_mul_ps(kept, x, keep);
                    }
                    _mm512_storeu_ps(c.add(at), x);
                }
            }
        }
    }
}

/// Times the product kernel on the training's shapes (`cargo run --release -p poserefer-method
/// --example gemm_speed`): microseconds per call and GFLOP/s, forward and weight gradient.
#[doc(hidden)]
pub fn gemm_speed(reps: usize) -> Vec<(&'static str, f64, f64)> {
    let (r, h) = (1600usize, 128usize);
    let x = vec![0.5f32; r * h];
    let w = vec![0.25f32; h * h];
    let mut out = vec![0f32; r * h];
    let mut dw = vec![0f32; h * h];
    let mut rows = Vec::new();
    for (name, f) in [("fwd  1600x128x128", 0), ("dW   128x128x1600", 1)] {
        let t = std::time::Instant::now();
        for _ in 0..reps.max(1) {
            if f == 0 {
                gemm(r, h, h, &x, h, 1, &w, &mut out);
            } else {
                gemm(h, h, r, &x, 1, h, &x, &mut dw);
            }
        }
        let s = t.elapsed().as_secs_f64() / reps.max(1) as f64;
        rows.push((name, s * 1e6, 2.0 * (r * h * h) as f64 / s / 1e9));
    }
    rows
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn rand_vec(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
    }

    fn close(a: &[f32], b: &[f32], tol: f32, what: &str) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        let scale = b.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= tol * scale,
                "{what}[{i}]: {x} vs {y} (scale {scale})"
            );
        }
    }

    fn flat(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    #[test]
    fn gemm_matches_a_naive_product_in_every_shape_and_stride() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for &(m, n, k) in &[
            (1, 1, 1),
            (7, 64, 5),
            (13, 128, 33),
            (6, 130, 17),
            (5, 1, 128),
            (1, 128, 200),
        ] {
            for transposed in [false, true] {
                let a = rand_vec(&mut rng, m * k);
                let (rs, cs) = if transposed { (1, m) } else { (k, 1) };
                let b = rand_vec(&mut rng, k * n);
                let c0 = rand_vec(&mut rng, m * n);
                let mut c = c0.clone();
                gemm(m, n, k, &a, rs, cs, &b, &mut c);
                let mut want = c0.clone();
                for i in 0..m {
                    for j in 0..n {
                        let mut s = 0f64;
                        for p in 0..k {
                            s += f64::from(a[i * rs + p * cs]) * f64::from(b[p * n + j]);
                        }
                        want[i * n + j] = (f64::from(c0[i * n + j]) + s) as f32;
                    }
                }
                close(&c, &want, 1e-5, &format!("{m}x{n}x{k} t={transposed}"));
                // The portable loop alone (what a CPU without AVX-512 runs).
                let mut p = c0.clone();
                gemm_portable(m, n, k, &a, rs, cs, &b, &mut p, 0);
                close(
                    &p,
                    &want,
                    1e-5,
                    &format!("portable {m}x{n}x{k} t={transposed}"),
                );
            }
        }
    }

    /// The reference: candle's unfused ops, differentiated by candle.
    fn unfused_linear(
        x: &Tensor,
        w: &Tensor,
        a: &Tensor,
        idx: Option<&[u32]>,
        relu: bool,
        mask: Option<&Tensor>,
    ) -> Tensor {
        let rows = x.dim(0).unwrap();
        let gathered = match idx {
            Some(i) => a
                .index_select(&Tensor::new(i, &Device::Cpu).unwrap(), 0)
                .unwrap(),
            None => a.broadcast_as((rows, a.dim(1).unwrap())).unwrap(),
        };
        let mut y = x.matmul(&w.t().unwrap()).unwrap().add(&gathered).unwrap();
        if relu {
            y = y.relu().unwrap();
        }
        if let Some(m) = mask {
            y = y.mul(m).unwrap();
        }
        y
    }

    fn mask_of(rng: &mut ChaCha8Rng, n: usize) -> Mask {
        let threshold = (0.3f64 * 65536.0).round() as u32;
        Mask {
            words: (0..n).map(|_| rng.random::<u16>()).collect(),
            threshold,
            keep: (65536.0 / (65536.0 - f64::from(threshold))) as f32,
        }
    }

    #[test]
    fn linear_forward_and_gradients_match_candle_autograd() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let dev = Device::Cpu;
        // (rows, k, n, a_rows, indexed, relu, dropout)
        for &(rows, k, n, a_rows, indexed, relu, dropout) in &[
            (50, 6, 128, 4, true, true, true),
            (37, 128, 128, 1, false, true, true),
            (20, 128, 128, 1, false, true, false),
            (45, 128, 1, 1, false, false, false),
            (3, 384, 128, 1, false, false, false),
            (9, 16, 70, 5, true, false, true),
            (31, 128, 200, 1, false, true, true),
        ] {
            let x =
                candle_core::Var::from_vec(rand_vec(&mut rng, rows * k), (rows, k), &dev).unwrap();
            let w = candle_core::Var::from_vec(rand_vec(&mut rng, n * k), (n, k), &dev).unwrap();
            let a = candle_core::Var::from_vec(rand_vec(&mut rng, a_rows * n), (a_rows, n), &dev)
                .unwrap();
            let idx: Option<Vec<u32>> = indexed.then(|| {
                (0..rows)
                    .map(|_| rng.random_range(0..a_rows as u32))
                    .collect()
            });
            let mask = dropout.then(|| mask_of(&mut rng, rows * n));
            let upstream = Tensor::from_vec(rand_vec(&mut rng, rows * n), (rows, n), &dev).unwrap();
            let op = Linear {
                idx: idx.clone().map(Arc::new),
                epi: Epilogue {
                    relu,
                    mask: mask.clone().map(Arc::new),
                },
                transposed: None,
            };
            let fused = x
                .as_tensor()
                .apply_op3(w.as_tensor(), a.as_tensor(), op)
                .unwrap();
            let mask_t = mask.map(|m| Tensor::from_vec(m.factors(), (rows, n), &dev).unwrap());
            let plain = unfused_linear(
                x.as_tensor(),
                w.as_tensor(),
                a.as_tensor(),
                idx.as_deref(),
                relu,
                mask_t.as_ref(),
            );
            let what = format!("{rows}x{k}->{n}");
            close(&flat(&fused), &flat(&plain), 1e-5, &what);
            let gf = fused
                .mul(&upstream)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let gp = plain
                .mul(&upstream)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            for (name, v) in [("x", &x), ("w", &w), ("a", &a)] {
                close(
                    &flat(gf.get(v.as_tensor()).unwrap()),
                    &flat(gp.get(v.as_tensor()).unwrap()),
                    1e-5,
                    &format!("{what} d{name}"),
                );
            }
        }
    }

    #[test]
    fn linear_skips_gradients_of_constants() {
        let dev = Device::Cpu;
        let x = Tensor::ones((4, 3), candle_core::DType::F32, &dev).unwrap();
        let w = candle_core::Var::ones((2, 3), candle_core::DType::F32, &dev).unwrap();
        let a = Tensor::zeros((1, 2), candle_core::DType::F32, &dev).unwrap();
        let op = Linear {
            idx: None,
            epi: Epilogue::default(),
            transposed: None,
        };
        let y = x.apply_op3(w.as_tensor(), &a, op).unwrap();
        assert_eq!(flat(&y), vec![3.0; 8]);
        let g = y.sum_all().unwrap().backward().unwrap();
        assert!(g.get(&x).is_none() && g.get(&a).is_none());
        assert_eq!(flat(g.get(w.as_tensor()).unwrap()), vec![4.0; 6]);
    }

    #[test]
    fn pair_sum_forward_and_gradients_match_candle_autograd() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let dev = Device::Cpu;
        let (b, per, n, a_rows) = (5, 7, 128, 6);
        let rows = b * per;
        let u = candle_core::Var::from_vec(rand_vec(&mut rng, b * n), (b, n), &dev).unwrap();
        let c =
            candle_core::Var::from_vec(rand_vec(&mut rng, a_rows * n), (a_rows, n), &dev).unwrap();
        let idx: Vec<u32> = (0..rows)
            .map(|_| rng.random_range(0..a_rows as u32))
            .collect();
        let mask = mask_of(&mut rng, rows * n);
        let upstream = Tensor::from_vec(rand_vec(&mut rng, rows * n), (rows, n), &dev).unwrap();
        let op = PairSum {
            per,
            idx: Some(Arc::new(idx.clone())),
            epi: Epilogue {
                relu: true,
                mask: Some(Arc::new(mask.clone())),
            },
        };
        let fused = u.as_tensor().apply_op2(c.as_tensor(), op).unwrap();
        let plain = u
            .as_tensor()
            .unsqueeze(1)
            .unwrap()
            .broadcast_as((b, per, n))
            .unwrap()
            .reshape((rows, n))
            .unwrap()
            .add(
                &c.as_tensor()
                    .index_select(&Tensor::new(idx.as_slice(), &dev).unwrap(), 0)
                    .unwrap(),
            )
            .unwrap()
            .relu()
            .unwrap()
            .mul(&Tensor::from_vec(mask.factors(), (rows, n), &dev).unwrap())
            .unwrap();
        close(&flat(&fused), &flat(&plain), 1e-6, "pair sum");
        let gf = fused
            .mul(&upstream)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let gp = plain
            .mul(&upstream)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        for (name, v) in [("u", &u), ("c", &c)] {
            close(
                &flat(gf.get(v.as_tensor()).unwrap()),
                &flat(gp.get(v.as_tensor()).unwrap()),
                1e-5,
                &format!("pair sum d{name}"),
            );
        }
    }
}
