//! Training by the paper's recipe and scoring, on prepared samples.
//!
//! Batches are drawn within one room (its references share one candidate set), so training
//! batches carry no padding; the model still masks padding wherever batches mix rooms. The
//! order of samples and batches, the initial weights and the dropout masks all come from the
//! project's seeded generator: a seed and a thread count give the same bits.

use candle_core::backprop::GradStore;
use candle_core::{Device, Result, Tensor, Var};
use candle_nn::ParamsAdamW;
use rand::seq::SliceRandom;

use super::config::{ModelConfig, TrainingConfig};
use super::net::{
    Batch, Dropout, Mode, POSE_FEATURES, PoseRefer, Rng64, TEXT_DIM, cross_entropy, masked,
};
use super::prepare::Prepared;

/// Builds a batch from samples (padded to the largest candidate set among them).
pub fn make_batch(prep: &Prepared, indices: &[usize]) -> Result<Batch> {
    let b = indices.len();
    let n = indices
        .iter()
        .map(|&i| prep.candidates(&prep.samples[i]))
        .max()
        .unwrap_or(1)
        .max(1);
    let mut feats = vec![0f32; b * n * POSE_FEATURES];
    let mut utt = Vec::with_capacity(b * TEXT_DIM);
    let mut phrase = Vec::with_capacity(b * TEXT_DIM);
    let mut cats = vec![0u32; b * n];
    let mut mask = vec![0f32; b * n];
    let mut targets = Vec::with_capacity(b);
    let mut gesture = Vec::with_capacity(b);
    for (row, &i) in indices.iter().enumerate() {
        let s = &prep.samples[i];
        let room = &prep.rooms[s.room];
        let k = room.candidate_ids.len();
        feats[row * n * POSE_FEATURES..(row * n + k) * POSE_FEATURES].copy_from_slice(&s.features);
        utt.extend_from_slice(&s.utterance);
        phrase.extend_from_slice(&s.phrase);
        cats[row * n..row * n + k].copy_from_slice(&room.candidate_categories);
        mask[row * n..row * n + k].iter_mut().for_each(|m| *m = 1.0);
        targets.push(s.target as u32);
        gesture.push(s.gesture_score);
    }
    let dev = Device::Cpu;
    Ok(Batch {
        features: Tensor::from_vec(feats, (b, n, POSE_FEATURES), &dev)?,
        utterance: Tensor::from_vec(utt, (b, TEXT_DIM), &dev)?,
        phrase: Tensor::from_vec(phrase, (b, TEXT_DIM), &dev)?,
        categories: Tensor::from_vec(cats, b * n, &dev)?,
        mask: Tensor::from_vec(mask, (b, n), &dev)?,
        targets: Tensor::from_vec(targets, b, &dev)?,
        gesture: Tensor::from_vec(gesture, (b, 1), &dev)?,
        b,
        n,
    })
}

/// One epoch's batches: each room's samples shuffled and cut into batches, then the batches
/// shuffled.
pub fn epoch_batches(
    prep: &Prepared,
    indices: &[usize],
    batch: usize,
    rng: &mut Rng64,
) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    for room in 0..prep.rooms.len() {
        let mut mine: Vec<usize> = indices
            .iter()
            .copied()
            .filter(|&i| prep.samples[i].room == room)
            .collect();
        mine.shuffle(&mut rng.0);
        out.extend(mine.chunks(batch).map(<[usize]>::to_vec));
    }
    out.shuffle(&mut rng.0);
    out
}

/// The frozen category vectors as a tensor `[C, 384]`.
pub fn category_tensor(prep: &Prepared) -> Result<Tensor> {
    Tensor::from_vec(
        prep.category_vectors.clone(),
        (prep.categories.len(), TEXT_DIM),
        &Device::Cpu,
    )
}

/// AdamW, the same update as `candle_nn::AdamW` and in the same order of f32 operations, but
/// over plain vectors: candle's does about a dozen tensor ops (each allocating and sweeping its
/// output) per parameter per step, which cost more than this model's small layers.
#[derive(Debug)]
pub struct AdamW {
    vars: Vec<Var>,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    params: ParamsAdamW,
    t: i32,
}

impl AdamW {
    pub fn new(vars: Vec<Var>, params: ParamsAdamW) -> Result<Self> {
        let sizes: Vec<usize> = vars.iter().map(|v| v.as_tensor().elem_count()).collect();
        Ok(Self {
            m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            v: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            vars,
            params,
            t: 0,
        })
    }

    pub fn set_learning_rate(&mut self, lr: f64) {
        self.params.lr = lr;
    }

    /// Backpropagates `loss` and updates every parameter that has a gradient.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.step(&grads)
    }

    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.t += 1;
        let p = &self.params;
        // As candle-nn computes them: the scalars in f64, then each applied as an f32 factor.
        let scale_m = (1f64 / (1f64 - p.beta1.powi(self.t))) as f32;
        let scale_v = (1f64 / (1f64 - p.beta2.powi(self.t))) as f32;
        let decay = (1f64 - p.lr * p.weight_decay) as f32;
        let (b1, c1) = (p.beta1 as f32, (1.0 - p.beta1) as f32);
        let (b2, c2) = (p.beta2 as f32, (1.0 - p.beta2) as f32);
        let (eps, lr) = (p.eps as f32, p.lr as f32);
        for ((var, m), v) in self.vars.iter().zip(&mut self.m).zip(&mut self.v) {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let g = g.flatten_all()?.to_vec1::<f32>()?;
            let mut theta = var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            for (((th, m), v), &g) in theta.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(&g) {
                *m = *m * b1 + g * c1;
                *v = *v * b2 + (g * g) * c2;
                let m_hat = *m * scale_m;
                let v_hat = *v * scale_v;
                *th = *th * decay - (m_hat / (v_hat.sqrt() + eps)) * lr;
            }
            var.set(&Tensor::from_vec(
                theta,
                var.as_tensor().shape(),
                &Device::Cpu,
            )?)?;
        }
        Ok(())
    }
}

/// Keeps freed memory in the process instead of returning it to the system after every step.
///
/// A training step allocates and frees tensors of about 800 KB (`rows x 128` floats). glibc
/// serves blocks that size with `mmap` and returns them with `munmap` (and trims the heap top
/// past 128 KB free), so every step faulted in and zeroed the same pages again: about a fifth of
/// an epoch's time here. Raising the thresholds (once per process, before training) makes the
/// heap reuse them. Other allocators and platforms are left as they are.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            unsafe extern "C" {
                fn mallopt(param: i32, value: i32) -> i32;
            }
            const M_TRIM_THRESHOLD: i32 = -1;
            const M_TOP_PAD: i32 = -2;
            const M_MMAP_THRESHOLD: i32 = -3;
            // SAFETY: mallopt only changes glibc's allocation thresholds; it is called once,
            // before this process's training allocates.
            unsafe {
                mallopt(M_MMAP_THRESHOLD, 64 << 20);
                mallopt(M_TRIM_THRESHOLD, 256 << 20);
                mallopt(M_TOP_PAD, 16 << 20);
            }
        });
    }
}

/// Called after every optimiser step with (step, total steps, loss).
pub type Progress<'a> = &'a dyn Fn(usize, usize, f32);

/// Trains one model on the given samples.
pub fn train(
    prep: &Prepared,
    config: &ModelConfig,
    tc: &TrainingConfig,
    train_indices: &[usize],
    seed: u64,
    progress: Option<Progress<'_>>,
) -> Result<PoseRefer> {
    keep_freed_memory();
    let cats = category_tensor(prep)?;
    let model = PoseRefer::new(config, tc, &cats, seed)?;
    let vars: Vec<_> = model.vars().into_iter().map(|(_, v)| v).collect();
    if vars.is_empty() || tc.epochs == 0 {
        return Ok(model);
    }
    let params = ParamsAdamW {
        lr: tc.lr,
        beta1: tc.beta1,
        beta2: tc.beta2,
        eps: tc.adam_eps,
        weight_decay: tc.weight_decay,
    };
    let mut opt = AdamW::new(vars, params)?;
    let mut rng = Rng64::new(seed ^ 0x6261_7463);
    let mut drop_rng = Rng64::new(seed ^ 0x6472_6f70);
    let per_epoch = epoch_batches(prep, train_indices, tc.batch, &mut Rng64::new(0)).len();
    let total = per_epoch * tc.epochs;
    let mut step = 0usize;
    for _ in 0..tc.epochs {
        for indices in epoch_batches(prep, train_indices, tc.batch, &mut rng) {
            // Cosine schedule per step, from lr to 0, no warm-up.
            let lr =
                0.5 * tc.lr * (1.0 + (std::f64::consts::PI * step as f64 / total as f64).cos());
            opt.set_learning_rate(lr);
            let batch = make_batch(prep, &indices)?;
            let out = model.forward(
                &batch,
                Mode::Fused,
                Some(Dropout {
                    rng: &mut drop_rng,
                    p: tc.dropout,
                }),
            )?;
            let loss = cross_entropy(&out.logits, &batch.mask, &batch.targets)?;
            opt.backward_step(&loss)?;
            step += 1;
            if let Some(p) = progress {
                p(step, total, loss.to_scalar::<f32>().unwrap_or(f32::NAN));
            }
        }
    }
    Ok(model)
}

/// One sample's scores from a model.
#[derive(Debug, Clone)]
pub struct Scored {
    pub sample: usize,
    /// One score per real candidate (the logits the decision ranks by).
    pub scores: Vec<f32>,
    pub alpha: Option<f32>,
}

/// Scores samples (no dropout), in batches of one room.
pub fn score(
    model: &PoseRefer,
    prep: &Prepared,
    indices: &[usize],
    mode: Mode,
    batch: usize,
) -> Result<Vec<Scored>> {
    let mut out = Vec::with_capacity(indices.len());
    for room in 0..prep.rooms.len() {
        let mine: Vec<usize> = indices
            .iter()
            .copied()
            .filter(|&i| prep.samples[i].room == room)
            .collect();
        for chunk in mine.chunks(batch.max(1)) {
            let b = make_batch(prep, chunk)?;
            let o = model.forward(&b, mode, None)?;
            let logits = masked(&o.logits, &b.mask)?.to_vec2::<f32>()?;
            let alpha = match &o.alpha {
                Some(a) => Some(a.flatten_all()?.to_vec1::<f32>()?),
                None => None,
            };
            for (row, &i) in chunk.iter().enumerate() {
                let k = prep.candidates(&prep.samples[i]);
                out.push(Scored {
                    sample: i,
                    scores: logits[row][..k].to_vec(),
                    alpha: alpha.as_ref().map(|a| a[row]),
                });
            }
        }
    }
    out.sort_by_key(|s| s.sample);
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::dataset::RefType;
    use crate::model::prepare::{PreparedRoom, Sample};

    /// Two rooms (3 and 5 candidates), 3 categories, samples whose target is the candidate with
    /// the highest first feature.
    fn toy() -> Prepared {
        let rooms = vec![
            PreparedRoom {
                room_id: "A".into(),
                candidate_ids: vec!["a0".into(), "a1".into(), "a2".into()],
                candidate_categories: vec![0, 1, 2],
            },
            PreparedRoom {
                room_id: "B".into(),
                candidate_ids: (0..5).map(|i| format!("b{i}")).collect(),
                candidate_categories: vec![2, 1, 0, 1, 2],
            },
        ];
        let mut rng = Rng64::new(9);
        let mut samples = Vec::new();
        for i in 0..40 {
            let room = i % 2;
            let n = rooms[room].candidate_ids.len();
            let target = i % n;
            let mut features = vec![0.1f32; n * POSE_FEATURES];
            features[target * POSE_FEATURES] = 1.0;
            let utterance: Vec<f32> = (0..TEXT_DIM)
                .map(|_| rand::Rng::random::<f32>(&mut rng.0) - 0.5)
                .collect();
            let phrase = utterance.iter().map(|x| x * 0.5).collect();
            samples.push(Sample {
                reference_id: format!("r{i:02}"),
                room,
                features,
                utterance,
                phrase,
                target,
                ref_type: RefType::Exact,
                tier: None,
                gesture_score: 0.5,
                has_motion: true,
            });
        }
        Prepared {
            categories: vec!["x".into(), "y".into(), "z".into()],
            category_vectors: vec![0.01; 3 * TEXT_DIM],
            rooms,
            samples,
        }
    }

    fn tc(epochs: usize) -> TrainingConfig {
        let mut t = TrainingConfig::shipped().unwrap();
        t.epochs = epochs;
        t
    }

    fn params(m: &PoseRefer) -> Vec<(String, Vec<f32>)> {
        m.vars()
            .into_iter()
            .map(|(n, v)| (n, v.as_tensor().flatten_all().unwrap().to_vec1().unwrap()))
            .collect()
    }

    #[test]
    fn adamw_equals_candle_nn_adamw_bit_for_bit() {
        use candle_nn::Optimizer;
        let params = ParamsAdamW {
            lr: 1e-2,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-4,
        };
        let mut rng = Rng64::new(1);
        let init: Vec<f32> = (0..300)
            .map(|_| rand::Rng::random::<f32>(&mut rng.0) - 0.5)
            .collect();
        let target = Tensor::from_vec(
            init.iter().map(|x| x * 3.0).collect(),
            (3, 100),
            &Device::Cpu,
        )
        .unwrap();
        let ours = Var::from_vec(init.clone(), (3, 100), &Device::Cpu).unwrap();
        let theirs = Var::from_vec(init, (3, 100), &Device::Cpu).unwrap();
        let mut a = AdamW::new(vec![ours.clone()], params.clone()).unwrap();
        let mut b = candle_nn::AdamW::new(vec![theirs.clone()], params).unwrap();
        for step in 0..20 {
            let lr = 1e-2 / f64::from(step + 1);
            a.set_learning_rate(lr);
            b.set_learning_rate(lr);
            let loss = |v: &Var| {
                v.as_tensor()
                    .sub(&target)
                    .unwrap()
                    .sqr()
                    .unwrap()
                    .sum_all()
                    .unwrap()
            };
            a.backward_step(&loss(&ours)).unwrap();
            b.backward_step(&loss(&theirs)).unwrap();
            let x: Vec<f32> = ours.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
            let y: Vec<f32> = theirs.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
            assert_eq!(x, y, "step {step}");
        }
    }

    #[test]
    fn training_is_bit_for_bit_reproducible() {
        let prep = toy();
        let cfg = ModelConfig::shipped("PT_minilm").unwrap().unwrap();
        let idx: Vec<usize> = (0..prep.samples.len()).collect();
        let a = train(&prep, &cfg, &tc(2), &idx, 5, None).unwrap();
        let b = train(&prep, &cfg, &tc(2), &idx, 5, None).unwrap();
        let c = train(&prep, &cfg, &tc(2), &idx, 6, None).unwrap();
        assert_eq!(params(&a), params(&b));
        assert_ne!(params(&a), params(&c));
    }

    #[test]
    fn pathways_share_no_parameter_and_the_gate_starts_at_zero() {
        let prep = toy();
        let cats = category_tensor(&prep).unwrap();
        for name in [
            "PT",
            "PT_minilm",
            "PT_minilm_both",
            "PT_nocat",
            "PT_minilm_gated",
            "PT_anchored",
        ] {
            let cfg = ModelConfig::shipped(name).unwrap().unwrap();
            let m = PoseRefer::new(&cfg, &tc(1), &cats, 1).unwrap();
            let pose: Vec<_> = m
                .vars()
                .into_iter()
                .filter(|(n, _)| n.starts_with("pose."))
                .map(|(_, v)| v.as_tensor().id())
                .collect();
            let text: Vec<_> = m
                .vars()
                .into_iter()
                .filter(|(n, _)| n.starts_with("text."))
                .map(|(_, v)| v.as_tensor().id())
                .collect();
            assert!(!pose.is_empty() && !text.is_empty());
            assert!(
                pose.iter().all(|p| !text.contains(p)),
                "{name}: a tensor in both pathways"
            );
            let g: Vec<f32> = m.gate.as_ref().unwrap().w.as_tensor().to_vec1().unwrap();
            assert!(g.iter().all(|&w| w == 0.0), "{name}: w = 0 at start");
            let batch = make_batch(&prep, &[0, 2]).unwrap();
            let a: Vec<f32> = m
                .forward(&batch, Mode::Fused, None)
                .unwrap()
                .alpha
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            assert!(a.iter().all(|&x| (x - 0.5).abs() < 1e-7));
        }
    }

    #[test]
    fn padding_changes_no_real_score() {
        let prep = toy();
        let cats = category_tensor(&prep).unwrap();
        let cfg = ModelConfig::shipped("PT_minilm").unwrap().unwrap();
        let m = PoseRefer::new(&cfg, &tc(1), &cats, 1).unwrap();
        // Sample 0 is in room A (3 candidates); batched with a room-B sample it is padded to 5.
        let alone = make_batch(&prep, &[0]).unwrap();
        let padded = make_batch(&prep, &[0, 1]).unwrap();
        assert_eq!((alone.n, padded.n), (3, 5));
        let a: Vec<Vec<f32>> = m
            .forward(&alone, Mode::Fused, None)
            .unwrap()
            .logits
            .to_vec2()
            .unwrap();
        let p: Vec<Vec<f32>> = m
            .forward(&padded, Mode::Fused, None)
            .unwrap()
            .logits
            .to_vec2()
            .unwrap();
        for k in 0..3 {
            assert!((a[0][k] - p[0][k]).abs() < 1e-5, "{a:?} {p:?}");
        }
    }

    #[test]
    fn text_scores_are_constant_without_categories_and_z_to_zero() {
        let prep = toy();
        let cats = category_tensor(&prep).unwrap();
        let cfg = ModelConfig::shipped("PT_nocat").unwrap().unwrap();
        let m = PoseRefer::new(&cfg, &tc(1), &cats, 1).unwrap();
        let batch = make_batch(&prep, &[1, 3]).unwrap();
        let z: Vec<Vec<f32>> = m
            .forward(&batch, Mode::TextOnly, None)
            .unwrap()
            .logits
            .to_vec2()
            .unwrap();
        assert!(
            z.iter().flatten().all(|v| v.is_finite() && v.abs() < 1e-3),
            "{z:?}"
        );
    }

    /// At the start the anchored text pathway is the zero-shot phrase baseline times 20: the
    /// correction's last layer is zero. Training moves it.
    #[test]
    fn the_anchored_text_pathway_starts_as_the_zero_shot_phrase_baseline() {
        let mut prep = toy();
        let mut rng = Rng64::new(4);
        prep.category_vectors = (0..3 * TEXT_DIM)
            .map(|_| rand::Rng::random::<f32>(&mut rng.0) - 0.5)
            .collect();
        let cats = category_tensor(&prep).unwrap();
        let cfg = ModelConfig::shipped("T_anchored").unwrap().unwrap();
        let idx: Vec<usize> = (0..prep.samples.len()).collect();
        let fresh = PoseRefer::new(&cfg, &tc(1), &cats, 1).unwrap();
        let scored = score(&fresh, &prep, &idx, Mode::TextOnly, 1).unwrap();
        let zero =
            crate::model::eval::zero_shot_of(&prep, crate::model::eval::ZeroShotText::Phrase);
        for (a, z) in scored.iter().zip(&zero) {
            assert_eq!(a.sample, z.sample);
            for (x, y) in a.scores.iter().zip(&z.scores) {
                assert!((x - 20.0 * y).abs() < 1e-5, "{x} vs 20 x {y}");
            }
        }
        let trained = train(&prep, &cfg, &tc(3), &idx, 1, None).unwrap();
        let t = trained.text.as_ref().unwrap();
        assert!(t.anchor_scale().is_some_and(|b| b != 20.0));
        let moved = score(&trained, &prep, &idx, Mode::TextOnly, 1).unwrap();
        assert_ne!(moved[0].scores, scored[0].scores, "training moved nothing");
    }

    /// The evidence gate starts at one half whatever the evidence: how far each pathway's best
    /// candidate stands out, in z units over the real candidates (the scale of the scores does
    /// not move it).
    #[test]
    fn the_evidence_gate_starts_at_a_half_and_its_evidence_is_the_best_z_score() {
        use crate::model::net::evidence;
        let flat = Tensor::new(&[[1f32, 1.0, 1.0, 7.0]], &Device::Cpu).unwrap();
        let sure = Tensor::new(&[[0f32, 40.0, 0.0, -3.0]], &Device::Cpu).unwrap();
        let sure_scaled = Tensor::new(&[[0f32, 4.0, 0.0, -9.0]], &Device::Cpu).unwrap();
        let mask = Tensor::new(&[[1f32, 1.0, 1.0, 0.0]], &Device::Cpu).unwrap();
        let e: Vec<Vec<f32>> = evidence(&sure, &flat, &mask, 1e-5)
            .unwrap()
            .to_vec2()
            .unwrap();
        // Text (the same over the three real candidates) first: 0; then pose: one of three
        // stands out by sqrt(2).
        assert!(e[0][0].abs() < 1e-3, "{e:?}");
        assert!((e[0][1] - 2f32.sqrt()).abs() < 1e-3, "{e:?}");
        let e2: Vec<Vec<f32>> = evidence(&sure_scaled, &flat, &mask, 1e-5)
            .unwrap()
            .to_vec2()
            .unwrap();
        assert!(
            (e2[0][1] - e[0][1]).abs() < 1e-3,
            "scale-free: {e:?} {e2:?}"
        );
        let prep = toy();
        let cats = category_tensor(&prep).unwrap();
        let cfg = ModelConfig::shipped("PT_anchored").unwrap().unwrap();
        let m = PoseRefer::new(&cfg, &tc(1), &cats, 1).unwrap();
        let batch = make_batch(&prep, &[0, 2, 4]).unwrap();
        let a: Vec<f32> = m
            .forward(&batch, Mode::Fused, None)
            .unwrap()
            .alpha
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert!(a.iter().all(|&x| (x - 0.5).abs() < 1e-7), "{a:?}");
    }

    #[test]
    fn training_learns_the_toy_task() {
        let prep = toy();
        let cfg = ModelConfig::shipped("P").unwrap().unwrap();
        let idx: Vec<usize> = (0..prep.samples.len()).collect();
        let mut t = tc(60);
        t.lr = 1e-2;
        let m = train(&prep, &cfg, &t, &idx, 3, None).unwrap();
        let scored = score(&m, &prep, &idx, Mode::PoseOnly, 16).unwrap();
        let right = scored
            .iter()
            .filter(|s| {
                crate::model::eval::top_k(&s.scores, prep.samples[s.sample].target, 1) == 1.0
            })
            .count();
        assert!(right >= 36, "{right} of 40");
    }
}
