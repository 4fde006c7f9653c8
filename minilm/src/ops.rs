//! Fused, single-threaded CPU ops for the BERT layers: residual add + layer norm, and
//! self-attention straight from the fused QKV rows.
//!
//! Why: candle-nn's `layer_norm` and `softmax_last_dim` hand every call to the rayon pool and
//! block until it is done; for one 12-token utterance each hand-off (a cross-core wake-up,
//! tens of microseconds) costs more than the arithmetic, and there are 19 of them per forward.
//! These ops run on the calling thread, and attention reads q, k and v in place from the
//! `(tokens, 3 * hidden)` projection, so no permute/contiguous copies are made.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape};

fn contiguous<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str) -> Result<&'a [f32]> {
    let data = storage.as_slice::<f32>()?;
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => candle_core::bail!("{op}: input must be contiguous"),
    }
}

/// Layer normalisation over the last dimension, optionally of `x + residual`.
#[derive(Debug, Clone)]
pub(crate) struct LayerNormOp {
    weight: Vec<f32>,
    bias: Vec<f32>,
    eps: f64,
}

impl LayerNormOp {
    pub(crate) fn new(weight: Vec<f32>, bias: Vec<f32>, eps: f64) -> Self {
        Self { weight, bias, eps }
    }

    /// Normalises `row` in place. Moments in f64: exact enough that the summation order of
    /// f32 libraries does not matter.
    fn normalize(&self, row: &mut [f32]) {
        let n = row.len() as f64;
        let mean = row.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = row
            .iter()
            .map(|&v| {
                let d = f64::from(v) - mean;
                d * d
            })
            .sum::<f64>()
            / n;
        let inv = 1.0 / (var + self.eps).sqrt();
        for ((v, &w), &b) in row.iter_mut().zip(&self.weight).zip(&self.bias) {
            *v = ((f64::from(*v) - mean) * inv) as f32 * w + b;
        }
    }

    fn run(
        &self,
        x: &[f32],
        residual: Option<&[f32]>,
        shape: &Shape,
    ) -> Result<(CpuStorage, Shape)> {
        let h = self.weight.len();
        if shape.dims().last() != Some(&h) {
            candle_core::bail!("layer-norm: width {:?}, expected {h}", shape.dims().last());
        }
        let mut out = x.to_vec();
        if let Some(r) = residual {
            for (o, &r) in out.iter_mut().zip(r) {
                *o += r;
            }
        }
        for row in out.chunks_exact_mut(h) {
            self.normalize(row);
        }
        Ok((CpuStorage::F32(out), shape.clone()))
    }
}

impl CustomOp1 for LayerNormOp {
    fn name(&self) -> &'static str {
        "layer-norm"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        self.run(contiguous(s, l, "layer-norm")?, None, l.shape())
    }
}

impl CustomOp2 for LayerNormOp {
    fn name(&self) -> &'static str {
        "add-layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        if l1.shape() != l2.shape() {
            candle_core::bail!(
                "add-layer-norm: shapes {:?} and {:?}",
                l1.shape(),
                l2.shape()
            );
        }
        let x = contiguous(s1, l1, "add-layer-norm")?;
        let r = contiguous(s2, l2, "add-layer-norm")?;
        self.run(x, Some(r), l1.shape())
    }
}

/// Multi-head self-attention over `(batch * seq, 3 * hidden)` rows laid out `[q | k | v]`,
/// heads contiguous within each; sequence `b` attends to its first `lens[b]` tokens only
/// (the exact effect of Hugging Face's additive `finfo.min` mask, whose exponentials are 0).
#[derive(Debug, Clone)]
pub(crate) struct AttentionOp<'a> {
    pub(crate) seq: usize,
    pub(crate) heads: usize,
    pub(crate) head_dim: usize,
    pub(crate) lens: &'a [usize],
}

/// Dot product with eight partial sums, which the compiler turns into SIMD.
#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ac, ar) = a.split_at(a.len() - a.len() % 8);
    let (bc, br) = b.split_at(ac.len());
    for (x, y) in ac.chunks_exact(8).zip(bc.chunks_exact(8)) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    let mut s = acc.iter().sum::<f32>();
    for (x, y) in ar.iter().zip(br) {
        s += x * y;
    }
    s
}

impl CustomOp1 for AttentionOp<'_> {
    fn name(&self) -> &'static str {
        "self-attention"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let qkv = contiguous(s, l, "self-attention")?;
        let (nh, hd, seq) = (self.heads, self.head_dim, self.seq);
        let h = nh * hd;
        let batch = self.lens.len();
        if l.dims() != [batch * seq, 3 * h] {
            candle_core::bail!(
                "self-attention: input {:?}, expected {:?}",
                l.dims(),
                [batch * seq, 3 * h]
            );
        }
        let scale = 1.0 / (hd as f32).sqrt();
        let mut out = vec![0.0f32; batch * seq * h];
        let mut scores = vec![0.0f32; seq];
        for (b, &len) in self.lens.iter().enumerate() {
            if len == 0 || len > seq {
                candle_core::bail!("self-attention: sequence {b} has length {len} of {seq}");
            }
            let rows = &qkv[b * seq * 3 * h..(b + 1) * seq * 3 * h];
            for head in 0..nh {
                let (qo, ko, vo) = (head * hd, h + head * hd, 2 * h + head * hd);
                for i in 0..seq {
                    let q = &rows[i * 3 * h + qo..i * 3 * h + qo + hd];
                    let mut max = f32::NEG_INFINITY;
                    for (j, sc) in scores[..len].iter_mut().enumerate() {
                        let k = &rows[j * 3 * h + ko..j * 3 * h + ko + hd];
                        *sc = dot(q, k) * scale;
                        max = max.max(*sc);
                    }
                    let mut sum = 0.0f32;
                    for sc in &mut scores[..len] {
                        *sc = (*sc - max).exp();
                        sum += *sc;
                    }
                    let inv = 1.0 / sum;
                    let o = &mut out[(b * seq + i) * h + qo..(b * seq + i) * h + qo + hd];
                    for (j, &p) in scores[..len].iter().enumerate() {
                        let v = &rows[j * 3 * h + vo..j * 3 * h + vo + hd];
                        let p = p * inv;
                        for (o, &v) in o.iter_mut().zip(v) {
                            *o += p * v;
                        }
                    }
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((batch * seq, h))))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use candle_core::{D, Device, Tensor};

    fn close(a: &Tensor, b: &Tensor, tol: f32) {
        let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() <= tol * (1.0 + y.abs()), "{x} vs {y}");
        }
    }

    #[test]
    fn add_layer_norm_matches_candle() {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 2.0, (5, 48), &dev).unwrap();
        let r = Tensor::randn(0f32, 1.0, (5, 48), &dev).unwrap();
        let w = Tensor::randn(1f32, 0.1, 48, &dev).unwrap();
        let b = Tensor::randn(0f32, 0.1, 48, &dev).unwrap();
        let op = LayerNormOp::new(w.to_vec1().unwrap(), b.to_vec1().unwrap(), 1e-12);
        let want = candle_nn::ops::layer_norm(&(&x + &r).unwrap(), &w, &b, 1e-12).unwrap();
        close(&x.apply_op2_no_bwd(&r, &op).unwrap(), &want, 1e-5);
        let want = candle_nn::ops::layer_norm(&x, &w, &b, 1e-12).unwrap();
        close(&x.apply_op1_no_bwd(&op).unwrap(), &want, 1e-5);
    }

    #[test]
    fn attention_matches_masked_softmax_reference() {
        let dev = Device::Cpu;
        let (batch, seq, nh, hd) = (3, 7, 4, 8);
        let h = nh * hd;
        let lens = [7, 3, 5];
        let qkv = Tensor::randn(0f32, 1.0, (batch * seq, 3 * h), &dev).unwrap();
        let got = qkv
            .apply_op1_no_bwd(&AttentionOp {
                seq,
                heads: nh,
                head_dim: hd,
                lens: &lens,
            })
            .unwrap();
        // Reference: the textbook form with an additive mask, as Hugging Face computes it.
        let t = qkv
            .reshape((batch, seq, 3, nh, hd))
            .unwrap()
            .permute((2, 0, 3, 1, 4))
            .unwrap()
            .contiguous()
            .unwrap();
        let (q, k, v) = (t.get(0).unwrap(), t.get(1).unwrap(), t.get(2).unwrap());
        let mut mask = vec![0f32; batch * seq];
        for (b, &len) in lens.iter().enumerate() {
            for j in len..seq {
                mask[b * seq + j] = f32::MIN;
            }
        }
        let mask = Tensor::from_vec(mask, (batch, 1, 1, seq), &dev).unwrap();
        let scores = (q.matmul(&k.t().unwrap()).unwrap() / (hd as f64).sqrt()).unwrap();
        let probs =
            candle_nn::ops::softmax(&scores.broadcast_add(&mask).unwrap(), D::Minus1).unwrap();
        let want = probs
            .matmul(&v)
            .unwrap()
            .transpose(1, 2)
            .unwrap()
            .reshape((batch * seq, h))
            .unwrap();
        close(&got, &want, 1e-5);
    }
}
