//! Room layouts: furniture on the floor, the seating group in the middle, things on the walls,
//! and small objects clustered on tables and shelves.

use rand::Rng;
use rand::seq::IndexedRandom;
use rand_chacha::ChaCha8Rng;

use super::config::{ObjectKind, Placement, RoomParams, SynthConfig};
use poserefer_method::geometry::Vec3;

/// A generated object, in the project frame (x right, y up, z; the room spans
/// `[0, width] x [0, depth]` on the floor).
#[derive(Debug, Clone)]
pub struct GenObject {
    pub id: String,
    pub label: String,
    /// Index into the catalogue; `None` for structure (wall, floor).
    pub kind: Option<usize>,
    pub center: Vec3,
    pub size: Vec3,
    /// The colour a speaker sees (from `room.colours`; not written to the scene file).
    pub colour: String,
}

impl GenObject {
    pub fn volume(&self) -> f64 {
        f64::from(self.size.x * self.size.y * self.size.z)
    }

    /// The area of the largest face of the box (square metres).
    pub fn largest_face(&self) -> f64 {
        let (x, y, z) = (
            f64::from(self.size.x),
            f64::from(self.size.y),
            f64::from(self.size.z),
        );
        (x * y).max(x * z).max(y * z)
    }
}

/// A surface small objects can stand on.
#[derive(Debug, Clone)]
struct Surface {
    min: [f32; 2],
    max: [f32; 2],
    height: f32,
    seat: bool,
    tv: bool,
}

#[derive(Debug, Clone)]
pub struct GenRoom {
    pub room_id: String,
    pub width: f32,
    pub depth: f32,
    pub objects: Vec<GenObject>,
    /// Floor footprints of the furniture (min x, min z, max x, max z), for keeping the
    /// speaker out of the sofa.
    pub footprints: Vec<[f32; 4]>,
}

impl GenRoom {
    /// Whether a floor point is clear of furniture by `margin` metres and inside the walls.
    pub fn is_free(&self, x: f32, z: f32, margin: f32) -> bool {
        x > margin
            && z > margin
            && x < self.width - margin
            && z < self.depth - margin
            && self.footprints.iter().all(|f| {
                x < f[0] - margin || x > f[2] + margin || z < f[1] - margin || z > f[3] + margin
            })
    }
}

fn hex8(rng: &mut ChaCha8Rng) -> String {
    format!("{:08x}", rng.random::<u32>())
}

/// The room number of an iTHOR id (`FloorPlan209` -> `209`).
fn room_number(room_id: &str) -> &str {
    room_id.trim_start_matches(|c: char| !c.is_ascii_digit())
}

/// Picks which catalogue kinds a room holds: the required ones, the ones this room must carry
/// so that every category appears somewhere (kind k goes to room k mod rooms), then weighted
/// draws, within each kind's maximum, until the room has its count.
fn choose_kinds(
    cfg: &SynthConfig,
    room_index: usize,
    params: &RoomParams,
    rng: &mut ChaCha8Rng,
) -> Vec<usize> {
    let n_rooms = cfg.rooms.len();
    let mut counts = vec![0usize; cfg.object.len()];
    let mut chosen = Vec::new();
    let add = |k: usize, counts: &mut Vec<usize>, chosen: &mut Vec<usize>| {
        counts[k] += 1;
        chosen.push(k);
    };
    for (k, o) in cfg.object.iter().enumerate() {
        if o.required || k % n_rooms == room_index {
            add(k, &mut counts, &mut chosen);
        }
    }
    // Fixtures hung from the ceiling count with the wall's: neither stands on the floor nor on
    // a surface.
    let share = |p: Placement| match p {
        Placement::Floor | Placement::Centre => 0,
        Placement::Wall | Placement::Ceiling => 1,
        _ => 2,
    };
    let targets = [
        (params.objects as f64 * cfg.room.floor_share).round() as usize,
        (params.objects as f64 * cfg.room.wall_share).round() as usize,
        params.objects,
    ];
    while chosen.len() < params.objects {
        let have = |g: usize| {
            chosen
                .iter()
                .filter(|&&k| share(cfg.object[k].place) == g)
                .count()
        };
        let group = if have(0) < targets[0] {
            0
        } else if have(1) < targets[1] {
            1
        } else {
            2
        };
        let pool: Vec<usize> = (0..cfg.object.len())
            .filter(|&k| share(cfg.object[k].place) == group && counts[k] < cfg.object[k].max)
            .collect();
        let pool = if pool.is_empty() {
            (0..cfg.object.len())
                .filter(|&k| counts[k] < cfg.object[k].max)
                .collect()
        } else {
            pool
        };
        let Ok(&k) = pool.choose_weighted(rng, |&k| cfg.object[k].weight) else {
            break;
        };
        add(k, &mut counts, &mut chosen);
    }
    // Furniture first (so surfaces exist), then walls, then what stands on surfaces.
    chosen.sort_by_key(|&k| {
        (
            share(cfg.object[k].place),
            matches!(cfg.object[k].place, Placement::Floor),
        )
    });
    chosen
}

/// Generates one room.
pub fn generate_room(cfg: &SynthConfig, room_index: usize, rng: &mut ChaCha8Rng) -> GenRoom {
    let params = &cfg.rooms[room_index];
    let (w, d) = (params.size_m[0] as f32, params.size_m[1] as f32);
    let mut room = GenRoom {
        room_id: params.room_id.clone(),
        width: w,
        depth: d,
        objects: Vec::new(),
        footprints: Vec::new(),
    };
    let mut surfaces: Vec<Surface> = Vec::new();
    let mut instance = vec![0usize; cfg.object.len()];
    let clearance = cfg.room.clearance_m as f32;
    let kinds = choose_kinds(cfg, room_index, params, rng);
    // The seating group faces the TV wall (z = 0) from the middle of the room.
    let centre = Vec3::new(w * 0.5, 0.0, d * 0.55);

    for k in kinds {
        let kind = &cfg.object[k];
        instance[k] += 1;
        let size = Vec3::new(
            kind.size[0] as f32,
            kind.size[1] as f32,
            kind.size[2] as f32,
        );
        let placed = match kind.place {
            Placement::Centre => place_centre(&room, kind, size, centre, clearance, rng),
            Placement::Floor => place_against_wall(&room, size, clearance, rng),
            Placement::Wall => Some(place_on_wall(
                &room,
                kind,
                size,
                cfg.room.wall_height_m as f32,
                rng,
            )),
            Placement::Surface | Placement::Seat | Placement::Tv => {
                place_on_surface(&surfaces, kind.place, size, rng)
            }
            Placement::Ceiling => Some(place_on_ceiling(
                &room,
                size,
                cfg.room.wall_height_m as f32,
                rng,
            )),
        };
        let Some((center, footprint_size)) = placed else {
            continue;
        };
        let label = if kind.labels.len() > 1 && rng.random_bool(cfg.room.modifier_label_share) {
            kind.labels[1..]
                .choose(rng)
                .cloned()
                .unwrap_or_else(|| kind.labels[0].clone())
        } else {
            kind.labels[0].clone()
        };
        let id = make_id(
            kind,
            &label,
            instance[k],
            &room.room_id,
            cfg.room.messy_id_share,
            &room.objects,
            rng,
        );
        if matches!(kind.place, Placement::Floor | Placement::Centre) && kind.size[1] > 0.05 {
            let fs = footprint_size;
            room.footprints.push([
                center.x - fs.x / 2.0,
                center.z - fs.z / 2.0,
                center.x + fs.x / 2.0,
                center.z + fs.z / 2.0,
            ]);
        }
        let fs = footprint_size;
        for &top in &kind.top {
            let top = top as f32;
            let height = if kind.place == Placement::Wall {
                center.y + top
            } else {
                top
            };
            surfaces.push(Surface {
                min: [center.x - fs.x / 2.0 + 0.05, center.z - fs.z / 2.0 + 0.05],
                max: [center.x + fs.x / 2.0 - 0.05, center.z + fs.z / 2.0 - 0.05],
                height,
                seat: kind.seat,
                tv: kind.labels[0] == "TVStand",
            });
        }
        room.objects.push(GenObject {
            id,
            label,
            kind: Some(k),
            center,
            size: footprint_size,
            colour: cfg.room.colours.choose(rng).cloned().unwrap_or_default(),
        });
    }
    // Structure, as in the published scene files.
    room.objects.push(GenObject {
        id: "Wall".into(),
        label: "Wall".into(),
        kind: None,
        center: Vec3::new(w / 2.0, cfg.room.wall_height_m as f32 / 2.0, 0.0),
        size: Vec3::new(w, cfg.room.wall_height_m as f32, 0.1),
        colour: String::new(),
    });
    room.objects.push(GenObject {
        id: "floor".into(),
        label: "Floor".into(),
        kind: None,
        center: Vec3::new(w / 2.0, 0.0, d / 2.0),
        size: Vec3::new(w, 0.02, d),
        colour: String::new(),
    });
    room
}

fn make_id(
    kind: &ObjectKind,
    label: &str,
    n: usize,
    room_id: &str,
    messy_share: f64,
    existing: &[GenObject],
    rng: &mut ChaCha8Rng,
) -> String {
    for _ in 0..8 {
        let id = match &kind.messy_id {
            Some(t) if rng.random_bool(messy_share) => t
                .replace("{hex}", &hex8(rng))
                .replace("{n}", &n.to_string())
                .replace("{room}", room_number(room_id)),
            _ => format!("{label}_{}", hex8(rng)),
        };
        if !existing.iter().any(|o| o.id == id) {
            return id;
        }
    }
    format!("{label}_{}_{n}", hex8(rng))
}

fn overlaps(room: &GenRoom, c: Vec3, s: Vec3, clearance: f32) -> bool {
    let (x0, z0, x1, z1) = (
        c.x - s.x / 2.0,
        c.z - s.z / 2.0,
        c.x + s.x / 2.0,
        c.z + s.z / 2.0,
    );
    x0 < 0.0
        || z0 < 0.0
        || x1 > room.width
        || z1 > room.depth
        || room.footprints.iter().any(|f| {
            x0 < f[2] + clearance
                && x1 > f[0] - clearance
                && z0 < f[3] + clearance
                && z1 > f[1] - clearance
        })
}

fn place_centre(
    room: &GenRoom,
    kind: &ObjectKind,
    size: Vec3,
    centre: Vec3,
    clearance: f32,
    rng: &mut ChaCha8Rng,
) -> Option<(Vec3, Vec3)> {
    let label = kind.labels[0].as_str();
    if label == "Rug" {
        // The rug lies under the group: nothing avoids it.
        return Some((Vec3::new(centre.x, 0.01, centre.z), size));
    }
    for attempt in 0..80 {
        let spread = 0.4 + attempt as f32 * 0.03;
        let (dx, dz) = match label {
            "CoffeeTable" => (0.0, 0.0),
            "Sofa" => (0.0, 1.0),
            _ => (
                rng.random_range(-1.8..1.8f32),
                rng.random_range(-0.6..1.2f32),
            ),
        };
        let c = Vec3::new(
            centre.x + dx + rng.random_range(-spread..spread),
            size.y / 2.0,
            centre.z + dz + rng.random_range(-spread..spread) * 0.5,
        );
        if !overlaps(room, c, size, clearance) {
            return Some((c, size));
        }
    }
    place_against_wall(room, size, clearance, rng)
}

fn place_against_wall(
    room: &GenRoom,
    size: Vec3,
    clearance: f32,
    rng: &mut ChaCha8Rng,
) -> Option<(Vec3, Vec3)> {
    for _ in 0..120 {
        let wall = rng.random_range(0..4u8);
        // Against the x walls, the object turns 90 degrees: its footprint swaps x and z.
        let s = if wall >= 2 {
            Vec3::new(size.z, size.y, size.x)
        } else {
            size
        };
        let c = match wall {
            0 => Vec3::new(
                rng.random_range(s.x / 2.0..room.width - s.x / 2.0),
                s.y / 2.0,
                s.z / 2.0 + 0.02,
            ),
            1 => Vec3::new(
                rng.random_range(s.x / 2.0..room.width - s.x / 2.0),
                s.y / 2.0,
                room.depth - s.z / 2.0 - 0.02,
            ),
            2 => Vec3::new(
                s.x / 2.0 + 0.02,
                s.y / 2.0,
                rng.random_range(s.z / 2.0..room.depth - s.z / 2.0),
            ),
            _ => Vec3::new(
                room.width - s.x / 2.0 - 0.02,
                s.y / 2.0,
                rng.random_range(s.z / 2.0..room.depth - s.z / 2.0),
            ),
        };
        if !overlaps(room, c, s, clearance) {
            return Some((c, s));
        }
    }
    None
}

fn place_on_wall(
    room: &GenRoom,
    kind: &ObjectKind,
    size: Vec3,
    wall_height: f32,
    rng: &mut ChaCha8Rng,
) -> (Vec3, Vec3) {
    let label = kind.labels[0].as_str();
    let y = match label {
        "LightSwitch" => 1.2,
        "Curtains" => 1.25,
        "Window" => 1.45,
        // A door stands on the floor.
        "Door" => size.y / 2.0,
        _ => rng.random_range(1.1..1.8f32),
    }
    .min(wall_height - size.y / 2.0);
    let wall = rng.random_range(0..4u8);
    let s = if wall >= 2 {
        Vec3::new(size.z, size.y, size.x)
    } else {
        size
    };
    let c = match wall {
        0 => Vec3::new(rng.random_range(0.5..room.width - 0.5), y, s.z / 2.0),
        1 => Vec3::new(
            rng.random_range(0.5..room.width - 0.5),
            y,
            room.depth - s.z / 2.0,
        ),
        2 => Vec3::new(s.x / 2.0, y, rng.random_range(0.5..room.depth - 0.5)),
        _ => Vec3::new(
            room.width - s.x / 2.0,
            y,
            rng.random_range(0.5..room.depth - 0.5),
        ),
    };
    (c, s)
}

/// A fixture under the ceiling, anywhere at least 0.8 m from the walls (its top at the
/// ceiling).
fn place_on_ceiling(
    room: &GenRoom,
    size: Vec3,
    wall_height: f32,
    rng: &mut ChaCha8Rng,
) -> (Vec3, Vec3) {
    let inside = |extent: f32, rng: &mut ChaCha8Rng| {
        let margin = 0.8f32.min(extent / 2.0);
        if margin < extent - margin {
            rng.random_range(margin..extent - margin)
        } else {
            extent / 2.0
        }
    };
    let x = inside(room.width, rng);
    let z = inside(room.depth, rng);
    (Vec3::new(x, wall_height - size.y / 2.0, z), size)
}

fn place_on_surface(
    surfaces: &[Surface],
    place: Placement,
    size: Vec3,
    rng: &mut ChaCha8Rng,
) -> Option<(Vec3, Vec3)> {
    let pool: Vec<&Surface> = surfaces
        .iter()
        .filter(|s| match place {
            Placement::Seat => s.seat,
            Placement::Tv => s.tv,
            _ => !s.seat,
        })
        .collect();
    let s = pool.choose(rng)?;
    let pick = |lo: f32, hi: f32, half: f32, rng: &mut ChaCha8Rng| {
        let (a, b) = (lo + half, hi - half);
        if a < b {
            rng.random_range(a..b)
        } else {
            0.5 * (lo + hi)
        }
    };
    let (x, z) = if place == Placement::Tv {
        (0.5 * (s.min[0] + s.max[0]), 0.5 * (s.min[1] + s.max[1]))
    } else {
        (
            pick(s.min[0], s.max[0], size.x / 2.0, rng),
            pick(s.min[1], s.max[1], size.z / 2.0, rng),
        )
    };
    Some((Vec3::new(x, s.height + size.y / 2.0, z), size))
}
