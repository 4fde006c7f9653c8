//! `poserefer show`: the paper's Figure 1 for one reference, as a picture (issue 17).
//!
//! Two views of the room at the reference's hold frame, side by side: from above, and in
//! perspective from behind the speaker. Both draw the candidates as boxes with their
//! categories, the speaker's skeleton, both arms' rays (elbow to wrist, extended) and the head's
//! direction, and the target. Under them: the utterance with its referring phrase marked, and,
//! with a bundle, the five best candidates of the fused model coloured by their rank, with each
//! pathway's score beside them. Drawn as SVG (plotters), and for `.png` rendered by resvg.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;
use poserefer_method::affordance::{arm_ray, body_ray, head_ray};
use poserefer_method::dataset::{Dataset, Reference};
use poserefer_method::geometry::Vec3;
use poserefer_method::model::bundle::{Manifest, ModelChoice};
use poserefer_method::model::runner::{Scoring, evaluate_with};
use poserefer_method::model::{Mode, ModelKind, Prepared};
use poserefer_method::skeleton::joint;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dataset (with motion).
    #[arg(long, default_value = "data/standin")]
    pub data: PathBuf,
    /// The reference's id (`reference_id` of its record).
    #[arg(long = "ref")]
    pub reference: String,
    /// A bundle: the picture then shows the five best candidates and each pathway's scores.
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// The bundle's configuration to score with.
    #[arg(long, default_value = "PT_minilm")]
    pub config: String,
    /// The picture: `.svg`, or `.png` (the same SVG rendered by resvg, at 1600 x 940).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long)]
    pub model_dir: Option<PathBuf>,
}

/// The parents of the body's first 22 joints (SMPL's kinematic tree; SMPL-X shares it).
const PARENTS: [usize; 22] = [
    0, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,
];
/// How far the rays are drawn, metres.
const RAY_M: f32 = 4.0;

/// One candidate's scores: fused, and each pathway's alone (`None` without a bundle).
#[derive(Debug, Clone, Default)]
struct Scores {
    /// (object id, fused, pose, text), best first, the first five.
    top: Vec<(String, f32, Option<f32>, Option<f32>)>,
    config: String,
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let Some(format) = a
        .out
        .extension()
        .and_then(|e| e.to_str())
        .and_then(Format::of)
    else {
        anyhow::bail!(
            "--out {}: the picture is written as SVG (.svg) or PNG (.png)",
            a.out.display()
        );
    };
    // With a bundle the data is loaded (and prepared) once, for the picture and the scores.
    let loaded = match &a.bundle {
        Some(_) => Some(super::common::load(&a.data, a.model_dir.clone())?),
        None => None,
    };
    let plain;
    let (data, filtered) = match &loaded {
        Some(l) => (&l.data, &l.filtered),
        None => {
            let d = Dataset::load(&a.data)
                .with_context(|| format!("reading the dataset at {}", a.data.display()))?;
            let f = d.filter();
            plain = (d, f);
            (&plain.0, &plain.1)
        }
    };
    let Some(r) = filtered
        .references
        .iter()
        .find(|r| data.records[r.record].reference_id == a.reference)
        .cloned()
    else {
        let known = data.records.iter().any(|r| r.reference_id == a.reference);
        anyhow::bail!(
            "--ref {:?}: {} in {}",
            a.reference,
            if known {
                "the validity filter drops this reference (no valid target, text, motion or window)"
            } else {
                "no record has this id"
            },
            a.data.display()
        );
    };
    let scores = match (&a.bundle, &loaded) {
        (Some(b), Some(l)) => Some(score(&a, b, &l.prep)?),
        _ => None,
    };
    let svg = draw(data, &r, scores.as_ref())?;
    match format {
        Format::Svg => {
            std::fs::write(&a.out, svg).with_context(|| format!("writing {}", a.out.display()))?
        }
        Format::Png => png(&svg, &a.out)?,
    }
    eprintln!("wrote {} ({})", a.out.display(), a.reference);
    Ok(ExitCode::SUCCESS)
}

/// The reference's candidates by the bundle's configuration: fused, then each pathway alone.
fn score(a: &Args, bundle: &Path, prep: &Prepared) -> anyhow::Result<Scores> {
    let manifest = Manifest::read(bundle)?;
    let entry = manifest.config_entry(&a.config)?;
    let Some(sample) = prep
        .samples
        .iter()
        .position(|s| s.reference_id == a.reference)
    else {
        anyhow::bail!("--ref {:?}: not among the prepared references", a.reference);
    };
    let scoring = Scoring {
        model: ModelChoice::Loro,
        unseen_fallback: false,
    };
    let run = |mode: Mode| -> anyhow::Result<Vec<f32>> {
        let scored = evaluate_with(bundle, &manifest, prep, &a.config, mode, &scoring)
            .with_context(|| format!("scoring with {}", a.config))?;
        scored
            .into_iter()
            .find(|s| s.sample == sample)
            .map(|s| s.scores)
            .ok_or_else(|| anyhow::anyhow!("{}: the reference was not scored", a.config))
    };
    let fused_mode = match entry.config.kind {
        ModelKind::Pose => Mode::PoseOnly,
        ModelKind::Text => Mode::TextOnly,
        _ => Mode::Fused,
    };
    let fused = run(fused_mode)?;
    let (pose, text) = if fused_mode == Mode::Fused {
        (Some(run(Mode::PoseOnly)?), Some(run(Mode::TextOnly)?))
    } else {
        (None, None)
    };
    let ids = &prep.rooms[prep.samples[sample].room].candidate_ids;
    let order = poserefer_method::model::eval::ranking(&fused, &a.reference, ids);
    Ok(Scores {
        top: order
            .iter()
            .take(5)
            .map(|&i| {
                (
                    ids[i].clone(),
                    fused[i],
                    pose.as_ref().map(|p| p[i]),
                    text.as_ref().map(|t| t[i]),
                )
            })
            .collect(),
        config: a.config.clone(),
    })
}

fn v3(p: [f64; 3]) -> Vec3 {
    Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32)
}

/// The colour of the candidate ranked `rank` (0 = best) among the five.
fn rank_colour(rank: usize) -> RGBColor {
    const RANKS: [RGBColor; 5] = [
        RGBColor(230, 85, 13),
        RGBColor(253, 141, 60),
        RGBColor(253, 174, 107),
        RGBColor(253, 208, 162),
        RGBColor(254, 230, 206),
    ];
    RANKS[rank.min(4)]
}

const TARGET: RGBColor = RGBColor(0, 140, 60);
const BODY: RGBColor = RGBColor(40, 40, 40);
const ARM_L: RGBColor = RGBColor(31, 119, 180);
const ARM_R: RGBColor = RGBColor(214, 39, 40);
const HEAD: RGBColor = RGBColor(148, 103, 189);

/// A candidate's box as drawn.
struct Drawn<'a> {
    id: &'a str,
    category: String,
    center: Vec3,
    size: Vec3,
    /// Its colour among the fused model's five best.
    rank: Option<RGBColor>,
    is_target: bool,
}

/// What both views draw: boxes, bones and rays in world coordinates.
struct Scene<'a> {
    boxes: Vec<Drawn<'a>>,
    bones: Vec<(Vec3, Vec3)>,
    rays: Vec<(Vec3, Vec3, RGBColor, &'static str)>,
    /// The speaker's pelvis and the way the perspective camera looks.
    pelvis: Vec3,
    look: Vec3,
}

fn scene<'a>(
    data: &'a Dataset,
    r: &Reference,
    scores: Option<&Scores>,
) -> anyhow::Result<Scene<'a>> {
    let room = &data.rooms[r.room];
    let motion = data.recordings[r.recording]
        .motion
        .as_ref()
        .ok_or_else(|| {
            anyhow::anyhow!("the recording has no motion: nothing to draw the speaker from")
        })?;
    let t = r.hold_frame.min(motion.frames.saturating_sub(1));
    let target = &room.objects[r.target];
    let boxes = room
        .candidates()
        .map(|o| {
            let rank = scores.and_then(|s| s.top.iter().position(|(id, ..)| *id == o.id));
            Drawn {
                id: o.id.as_str(),
                category: o.category.clone(),
                center: v3(o.center),
                size: v3(o.size),
                rank: rank.map(rank_colour),
                is_target: o.id == target.id,
            }
        })
        .collect();
    let joints = motion.joints.min(PARENTS.len());
    let bones = (1..joints)
        .map(|j| (motion.joint(t, PARENTS[j]), motion.joint(t, j)))
        .collect();
    let layout = data.metadata.joint_layout;
    let mut rays = Vec::new();
    for (ray, colour, name) in [
        (
            arm_ray(motion, t, joint::ELBOW_L, joint::WRIST_L),
            ARM_L,
            "left arm",
        ),
        (
            arm_ray(motion, t, joint::ELBOW_R, joint::WRIST_R),
            ARM_R,
            "right arm",
        ),
        (head_ray(motion, t, layout), HEAD, "head"),
    ] {
        if let Some((o, d)) = ray {
            rays.push((o, o + d * RAY_M, colour, name));
        }
    }
    // The camera stands behind the speaker and looks past them at the target, so both are in
    // view (the body's own facing is the listener's way, often far from the target).
    let (pelvis, facing) =
        body_ray(motion, t).unwrap_or((motion.joint(t, joint::PELVIS), Vec3::z()));
    let toward = v3(target.center) - pelvis;
    let look = if Vec3::new(toward.x, 0.0, toward.z).norm() > 0.3 {
        toward
    } else {
        facing
    };
    Ok(Scene {
        boxes,
        bones,
        rays,
        pelvis,
        look,
    })
}

/// What `--out` asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Svg,
    Png,
}

impl Format {
    fn of(ext: &str) -> Option<Self> {
        match ext {
            "svg" => Some(Self::Svg),
            "png" => Some(Self::Png),
            _ => None,
        }
    }
}

/// The picture as SVG text.
fn draw(data: &Dataset, r: &Reference, scores: Option<&Scores>) -> anyhow::Result<String> {
    let s = scene(data, r, scores)?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1600, 940)).into_drawing_area();
        let fail = |e: &dyn std::fmt::Display| anyhow::anyhow!("drawing the picture: {e}");
        root.fill(&WHITE).map_err(|e| fail(&e))?;
        let (views, caption) = root.split_vertically(720);
        let (top, side) = views.split_horizontally(760);
        top_down(&top, &s).map_err(|e| fail(&e))?;
        perspective(&side, &s).map_err(|e| fail(&e))?;
        text(&caption, data, r, scores).map_err(|e| fail(&e))?;
        root.present().map_err(|e| fail(&e))?;
    }
    Ok(svg)
}

/// The SVG rendered to a PNG with resvg, its text in the system's fonts (a host without a
/// sans-serif font gets the picture without its labels: said on stderr).
fn png(svg: &str, out: &Path) -> anyhow::Result<()> {
    use resvg::{tiny_skia, usvg};
    let mut opt = usvg::Options::default();
    let db = opt.fontdb_mut();
    db.load_system_fonts();
    // The picture asks for `sans-serif`, which fontdb maps to Arial: map it to a sans-serif
    // face this host has (Debian's DejaVu, or whatever comes first).
    let has = |name: &str| {
        db.faces()
            .any(|f| f.families.iter().any(|(n, _)| n == name))
    };
    let family = [
        "DejaVu Sans",
        "Liberation Sans",
        "Noto Sans",
        "FreeSans",
        "Arial",
    ]
    .into_iter()
    .find(|n| has(n))
    .map(str::to_owned)
    .or_else(|| {
        db.faces()
            .next()
            .and_then(|f| f.families.first().map(|(n, _)| n.clone()))
    });
    match family {
        Some(f) => db.set_sans_serif_family(f),
        None => eprintln!("warning: no system font found: the PNG has no text (the SVG has it)"),
    }
    let tree = usvg::Tree::from_str(svg, &opt).context("reading back the drawn SVG")?;
    let size = tree.size().to_int_size();
    let mut pixmap = tiny_skia::Pixmap::new(size.width(), size.height())
        .context("allocating the PNG's pixels")?;
    resvg::render(&tree, tiny_skia::Transform::default(), &mut pixmap.as_mut());
    pixmap
        .save_png(out)
        .with_context(|| format!("writing {}", out.display()))
}

type DrawResult = Result<(), DrawingAreaErrorKind<std::io::Error>>;

fn top_down(area: &DrawingArea<SVGBackend<'_>, Shift>, s: &Scene<'_>) -> DrawResult {
    let (mut x0, mut x1, mut z0, mut z1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for Drawn {
        center: c, size, ..
    } in &s.boxes
    {
        x0 = x0.min(c.x - size.x / 2.0);
        x1 = x1.max(c.x + size.x / 2.0);
        z0 = z0.min(c.z - size.z / 2.0);
        z1 = z1.max(c.z + size.z / 2.0);
    }
    let pad = 0.4;
    let mut chart = ChartBuilder::on(area)
        .caption("from above (x, z; metres)", ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(x0 - pad..x1 + pad, z1 + pad..z0 - pad)?;
    chart.configure_mesh().disable_mesh().draw()?;
    for Drawn {
        id,
        category,
        center: c,
        size,
        rank,
        is_target,
    } in &s.boxes
    {
        let (a, b) = (
            (c.x - size.x / 2.0, c.z - size.z / 2.0),
            (c.x + size.x / 2.0, c.z + size.z / 2.0),
        );
        if let Some(colour) = rank {
            chart.draw_series(std::iter::once(Rectangle::new([a, b], colour.filled())))?;
        }
        let edge = if *is_target {
            TARGET.stroke_width(3)
        } else {
            RGBColor(150, 150, 150).stroke_width(1)
        };
        chart.draw_series(std::iter::once(Rectangle::new([a, b], edge)))?;
        let label = if *is_target {
            format!("{category} (target: {id})")
        } else {
            category.clone()
        };
        let colour = if *is_target {
            TARGET
        } else {
            RGBColor(90, 90, 90)
        };
        chart.draw_series(std::iter::once(Text::new(
            label,
            (c.x, c.z),
            ("sans-serif", 11).into_font().color(&colour),
        )))?;
    }
    for (a, b) in &s.bones {
        chart.draw_series(LineSeries::new(
            [(a.x, a.z), (b.x, b.z)],
            BODY.stroke_width(2),
        ))?;
    }
    for (a, b, colour, name) in &s.rays {
        let colour = *colour;
        chart
            .draw_series(LineSeries::new(
                [(a.x, a.z), (b.x, b.z)],
                colour.stroke_width(2),
            ))?
            .label(*name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// A pinhole camera behind and above the speaker.
struct Camera {
    at: Vec3,
    right: Vec3,
    up: Vec3,
    forward: Vec3,
}

impl Camera {
    fn behind(pelvis: Vec3, facing: Vec3) -> Self {
        let f = Vec3::new(facing.x, 0.0, facing.z);
        let f = if f.norm() > 1e-6 {
            f.normalize()
        } else {
            Vec3::z()
        };
        let at = pelvis - f * 2.0 + Vec3::y() * 1.2;
        let look = pelvis + f * 3.0 - Vec3::y() * 0.2;
        let forward = (look - at).normalize();
        let right = forward.cross(&Vec3::y()).normalize();
        let up = right.cross(&forward);
        Self {
            at,
            right,
            up,
            forward,
        }
    }

    /// Screen coordinates (focal length 1), or `None` behind the camera.
    fn project(&self, p: &Vec3) -> Option<(f32, f32)> {
        let d = p - self.at;
        let z = d.dot(&self.forward);
        (z > 0.2).then(|| (d.dot(&self.right) / z, d.dot(&self.up) / z))
    }

    fn segment(&self, a: &Vec3, b: &Vec3) -> Option<[(f32, f32); 2]> {
        Some([self.project(a)?, self.project(b)?])
    }
}

fn perspective(area: &DrawingArea<SVGBackend<'_>, Shift>, s: &Scene<'_>) -> DrawResult {
    let cam = Camera::behind(s.pelvis, s.look);
    let mut chart = ChartBuilder::on(area)
        .caption(
            "in perspective, from behind the speaker",
            ("sans-serif", 20),
        )
        .margin(10)
        .build_cartesian_2d(-1.3f32..1.3f32, -0.9f32..0.9f32)?;
    for Drawn {
        category,
        center: c,
        size,
        rank,
        is_target,
        ..
    } in &s.boxes
    {
        let h = size * 0.5;
        let corner = |i: usize| {
            Vec3::new(
                c.x + if i & 1 == 0 { -h.x } else { h.x },
                c.y + if i & 2 == 0 { -h.y } else { h.y },
                c.z + if i & 4 == 0 { -h.z } else { h.z },
            )
        };
        let style = match (is_target, rank) {
            (true, _) => TARGET.stroke_width(3),
            (false, Some(colour)) => colour.stroke_width(2),
            (false, None) => RGBColor(170, 170, 170).stroke_width(1),
        };
        for (i, j) in [
            (0, 1),
            (2, 3),
            (4, 5),
            (6, 7),
            (0, 2),
            (1, 3),
            (4, 6),
            (5, 7),
            (0, 4),
            (1, 5),
            (2, 6),
            (3, 7),
        ] {
            if let Some(seg) = cam.segment(&corner(i), &corner(j)) {
                chart.draw_series(LineSeries::new(seg, style))?;
            }
        }
        if (*is_target || rank.is_some())
            && let Some(p) = cam.project(&(c + Vec3::y() * h.y))
        {
            chart.draw_series(std::iter::once(Text::new(
                category.clone(),
                p,
                ("sans-serif", 12).into_font(),
            )))?;
        }
    }
    for (a, b) in &s.bones {
        if let Some(seg) = cam.segment(a, b) {
            chart.draw_series(LineSeries::new(seg, BODY.stroke_width(3)))?;
        }
    }
    for (a, b, colour, _) in &s.rays {
        if let Some(seg) = cam.segment(a, b) {
            chart.draw_series(LineSeries::new(seg, colour.stroke_width(2)))?;
        }
    }
    Ok(())
}

fn text(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    data: &Dataset,
    r: &Reference,
    scores: Option<&Scores>,
) -> DrawResult {
    let rec = &data.records[r.record];
    let target = &data.rooms[r.room].objects[r.target];
    let font = ("sans-serif", 17).into_font();
    let marked = match rec.utterance.find(&rec.phrase) {
        Some(i) if !rec.phrase.is_empty() => format!(
            "\u{201c}{}[{}]{}\u{201d}",
            &rec.utterance[..i],
            rec.phrase,
            &rec.utterance[i + rec.phrase.len()..]
        ),
        _ => format!("\u{201c}{}\u{201d} (phrase: {})", rec.utterance, rec.phrase),
    };
    let mut lines = vec![
        format!(
            "{}  ({}, {}, hold frame {})",
            rec.reference_id,
            rec.ref_type.name(),
            data.rooms[r.room].room_id,
            r.hold_frame
        ),
        marked,
        format!("target: {} ({})", target.id, target.category),
    ];
    match scores {
        Some(s) => {
            lines.push(format!(
                "top-5 of {} (fused; pose / text pathway alone):",
                s.config
            ));
            for (rank, (id, fused, pose, text)) in s.top.iter().enumerate() {
                let cat = data.rooms[r.room]
                    .object(id)
                    .map_or("?", |o| o.category.as_str());
                let alone = |x: &Option<f32>| x.map_or("–".to_string(), |v| format!("{v:.2}"));
                lines.push(format!(
                    "  {}. {cat} ({id}): {fused:.2}; {} / {}{}",
                    rank + 1,
                    alone(pose),
                    alone(text),
                    if *id == target.id { "  <- target" } else { "" }
                ));
            }
        }
        None => lines
            .push("(no bundle: pass --bundle to see the top-5 and the pathways' scores)".into()),
    }
    for (i, l) in lines.iter().enumerate() {
        let colour = if i == 2 { TARGET } else { BLACK };
        area.draw(&Text::new(
            l.clone(),
            (20, 8 + 22 * i as i32),
            font.clone().color(&colour),
        ))?;
    }
    Ok(())
}
