//! Privileged perception, for training only: what the depth and labels buffers say about the
//! frame (enemies, resources, walls ahead) and the depth-detection map D(s) (paper IV-B).
//!
//! The bot never sees these buffers; at play time it relies on the model's learned mask and
//! auxiliary heads instead.

use crate::contract::{
    aux_width, AuxHead, AUX_COUNT, ENEMY_COLUMNS, RESOURCE_COLUMNS, SCREEN_HEIGHT, SCREEN_WIDTH,
};
use crate::{Error, Result};

/// One entry of the engine's labels list, in plain terms.
#[derive(Debug, Clone, PartialEq)]
pub struct SeenObject {
    pub object_id: u32,
    /// The actor's class name, e.g. `DoomPlayer`, `Medikit`, `DeadDoomPlayer`.
    pub name: String,
    /// ViZDoom's category for it (`Monster`, `Player`, `Self`, `Ammo`, `Gore`...), or empty
    /// when unknown.
    pub category: String,
    /// The value this object's pixels carry in the labels buffer.
    pub label_value: u8,
    /// Screen bounding box in pixels.
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
    /// Map position.
    pub position: [f64; 3],
}

impl SeenObject {
    /// This object as seen in the band of rows `top..top + count` handed on as a screen of
    /// its own (`obs::band`): its box moved up by `top` and clipped to the band, to nothing
    /// when it lies outside. (The engine's boxes are in whole-screen rows.)
    pub fn in_band(mut self, (top, count): (usize, usize)) -> SeenObject {
        let (top, bottom) = (top as u32, (top + count) as u32);
        let y0 = self.y.clamp(top, bottom);
        let y1 = self.y.saturating_add(self.height).clamp(top, bottom);
        self.y = y0 - top;
        self.height = y1 - y0;
        self
    }

    /// This object as seen in every `scale`-th pixel of the screen its box is in
    /// (`obs::subsampled`): the box over the pixels kept, those whose engine pixel it holds.
    pub fn at_scale(mut self, scale: u32) -> SeenObject {
        let kept = |from: u32, to: u32| (from.div_ceil(scale), to.div_ceil(scale));
        let (x0, x1) = kept(self.x, self.x.saturating_add(self.width));
        let (y0, y1) = kept(self.y, self.y.saturating_add(self.height));
        (self.x, self.width, self.y, self.height) = (x0, x1 - x0, y0, y1 - y0);
        self
    }
}

/// One frame's privileged buffers: 8-bit depth (higher is farther) and labels, both
/// `width * height`, row-major, plus the labels list and who we are.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    pub width: usize,
    pub height: usize,
    pub depth: &'a [u8],
    pub labels: &'a [u8],
    pub objects: &'a [SeenObject],
    /// Our own actor's id, when known.
    pub player_id: Option<u32>,
    /// Our own map position (POSITION_X/Y/Z), when known.
    pub own_position: Option<[f64; 3]>,
}

/// What an object on screen matters as.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ObjectClass {
    Enemy,
    Weapon,
    Ammo,
    Health,
    Armor,
    Other,
}

impl ObjectClass {
    /// Things the Resources Collector goes for.
    pub fn is_resource(self) -> bool {
        matches!(
            self,
            ObjectClass::Weapon | ObjectClass::Ammo | ObjectClass::Health | ObjectClass::Armor
        )
    }
}

const WEAPONS: &[&str] = &[
    "Chainsaw",
    "Pistol",
    "Shotgun",
    "SuperShotgun",
    "Chaingun",
    "RocketLauncher",
    "PlasmaRifle",
    "BFG9000",
];
const AMMO: &[&str] = &[
    "Clip",
    "ClipBox",
    "Shell",
    "ShellBox",
    "RocketAmmo",
    "RocketBox",
    "Cell",
    "CellPack",
    "Backpack",
];
// Megasphere gives armor too, but it is mostly health (up to 200).
const HEALTH: &[&str] = &[
    "Stimpack",
    "Medikit",
    "HealthBonus",
    "Soulsphere",
    "Megasphere",
    "Berserk",
];
const ARMOR: &[&str] = &["ArmorBonus", "GreenArmor", "BlueArmor"];
// Other players, and Doom's monsters for the single-player scenarios.
const ENEMIES: &[&str] = &[
    "DoomPlayer",
    "ZombieMan",
    "ShotgunGuy",
    "ChaingunGuy",
    "WolfensteinSS",
    "DoomImp",
    "Demon",
    "Spectre",
    "LostSoul",
    "Cacodemon",
    "HellKnight",
    "BaronOfHell",
    "Arachnotron",
    "PainElemental",
    "Revenant",
    "Fatso",
    "Archvile",
    "SpiderMastermind",
    "Cyberdemon",
];

/// The class of a ViZDoom label from its object name (case-insensitive) and category. The
/// category `Self` (our own player) and `Gore` (the engine names killed actors `Dead<Class>`)
/// are [`ObjectClass::Other`]; known Doom names come next; a name not in the tables falls
/// back to its category, which covers custom actors such as `deathmatch.wad`'s
/// `MarineChainsawVzd` (a `Monster`).
pub fn classify(name: &str, category: &str) -> ObjectClass {
    if category == "Self" || category == "Gore" || name.starts_with("Dead") {
        return ObjectClass::Other;
    }
    let is = |list: &[&str]| list.iter().any(|n| n.eq_ignore_ascii_case(name));
    if is(ENEMIES) {
        ObjectClass::Enemy
    } else if is(WEAPONS) {
        ObjectClass::Weapon
    } else if is(AMMO) {
        ObjectClass::Ammo
    } else if is(HEALTH) {
        ObjectClass::Health
    } else if is(ARMOR) {
        ObjectClass::Armor
    } else {
        match category {
            "Monster" | "Player" => ObjectClass::Enemy,
            "Weapon" => ObjectClass::Weapon,
            "Ammo" => ObjectClass::Ammo,
            "Health" => ObjectClass::Health,
            "Armor" => ObjectClass::Armor,
            _ => ObjectClass::Other,
        }
    }
}

/// An enemy or resource in view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sighting {
    pub object_id: u32,
    pub class: ObjectClass,
    /// Pixels from the screen centre (the crosshair) to the bounding box centre, divided by
    /// the screen diagonal: 0 on the crosshair, about 0.5 in a corner.
    pub crosshair_distance: f32,
    /// Signed horizontal offset of the box centre from the crosshair, divided by the screen
    /// width: negative to the left, about -0.5..0.5 (with a 90 degree field of view, about
    /// `bearing * 90` degrees to turn).
    pub bearing: f32,
    /// Lower median of the depth buffer over the object's own pixels (labels buffer equal to
    /// its label value, inside its box): robust to the odd pixel of a neighbour's edge.
    pub depth: u8,
    /// How many pixels of it are visible.
    pub pixels: usize,
}

/// Everything the option machinery, intrinsic rewards and masks need from one frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameInfo {
    pub enemies: Vec<Sighting>,
    pub resources: Vec<Sighting>,
    pub obstacle_ahead: bool,
    /// Where the view stays open farthest at eye level: the demonstrator's way on when
    /// nothing else calls. `None` where no depth is known (the bot's pixel view).
    pub open_way: Option<OpenWay>,
}

/// Bands the eye-level strip is cut into across the view to find the open way: 8 of 11.25
/// degrees, so that the middle two are the strip ahead that [`FrameInfo::obstacle_ahead`]
/// reads.
pub const WAY_BANDS: usize = 8;

/// The deepest of the [`WAY_BANDS`] bands of the eye-level strip, against the strip ahead.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OpenWay {
    /// Bearing of the deepest band's centre, as [`Sighting::bearing`] (negative: left).
    pub bearing: f32,
    /// That band's lower median depth.
    pub depth: u8,
    /// The strip ahead's (the middle quarter of the columns).
    pub ahead: u8,
}

/// Ahead farther than this (about 300 map units) leaves the way as it is.
pub const OPEN_AHEAD_DEPTH: u8 = 40;

impl OpenWay {
    /// Whether the way is worth turning to: the strip ahead ends within
    /// [`OPEN_AHEAD_DEPTH`] and the way goes on at least twice as far.
    pub fn beckons(&self) -> bool {
        self.ahead < OPEN_AHEAD_DEPTH && u16::from(self.depth) >= 2 * u16::from(self.ahead).max(1)
    }
}

impl FrameInfo {
    pub fn enemy_visible(&self) -> bool {
        !self.enemies.is_empty()
    }

    /// The enemy nearest the crosshair: the one to aim at.
    pub fn target_enemy(&self) -> Option<&Sighting> {
        nearest_to_crosshair(self.enemies.iter())
    }

    /// Whether a resource of `class` is in view.
    pub fn sees(&self, class: ObjectClass) -> bool {
        self.resources.iter().any(|s| s.class == class)
    }
}

/// The enemy column ([`ENEMY_COLUMNS`]) that a bearing falls in.
pub fn enemy_column(bearing: f32) -> usize {
    let column = ((bearing + 0.5) * ENEMY_COLUMNS as f32).floor();
    (column.max(0.0) as usize).min(ENEMY_COLUMNS - 1)
}

/// The bearing of an enemy column's centre.
pub fn column_bearing(column: usize) -> f32 {
    (column as f32 + 0.5) / ENEMY_COLUMNS as f32 - 0.5
}

/// The column to aim at from enemy-column scores: the highest-scoring column, if its score
/// is above `above` (for logits 0, the fixed "none" logit of `aux_logits`' column softmax,
/// or the bot's enemy threshold; for 0/1 targets one half); of equal scores, the one
/// nearest the crosshair.
pub fn aim_column(column_scores: &[f32], above: f32) -> Option<usize> {
    // In half-columns from the centre: exact, where bearings would round.
    let off = |c: usize| (2 * c + 1).abs_diff(ENEMY_COLUMNS);
    column_scores
        .iter()
        .enumerate()
        .filter(|(_, &score)| score > above)
        .max_by(|(a, sa), (b, sb)| sa.total_cmp(sb).then(off(*b).cmp(&off(*a))))
        .map(|(column, _)| column)
}

/// Where the enemy aimed at is, finer than a column: the centres of the [`aim_column`] and
/// its two neighbours, weighted by their share of the column softmax (`column_logits` are
/// its logits). An enemy on the line between two columns lights both about equally, one
/// in the middle of a column lights its neighbours about equally, so the weights place it
/// within the column; the column centre alone is up to 3.75 degrees off, more than a
/// player's half-width seen from 250 map units.
pub fn aim_bearing(column_logits: &[f32], above: f32) -> Option<f32> {
    let column = aim_column(column_logits, above)?;
    let near = column.saturating_sub(1)..(column + 2).min(column_logits.len());
    let top = column_logits[column];
    let (sum, weighted) = near.fold((0.0, 0.0), |(sum, weighted), c| {
        let weight = (column_logits[c] - top).exp();
        (sum + weight, weighted + weight * column_bearing(c))
    });
    Some(weighted / sum)
}

/// Turns aux targets (or logits) into those of the mirror image of the view they describe,
/// in place: the flags (enemy in view, wall ahead) hold as they are, the enemy columns swap
/// sides.
pub fn mirror_aux(aux: &mut [f32]) {
    let flags = AUX_COUNT.min(aux.len());
    aux[flags..].reverse();
}

/// The class `aux_logits`' column softmax is trained to: 0 for no enemy in view, `1 + c`
/// for the [`aim_column`] `c` of 0/1 column targets.
pub fn aim_class(column_targets: &[f32]) -> u32 {
    aim_column(column_targets, 0.5).map_or(0, |c| 1 + c as u32)
}

/// The aux heads' 0/1 targets for `frame`, in `aux_logits` order: enemy visible, obstacle
/// ahead, then with `enemy_columns` whether each column holds an enemy's centre.
pub fn aux_targets(frame: &FrameInfo, enemy_columns: bool) -> Vec<f32> {
    let mut targets = vec![0.0; aux_width(enemy_columns)];
    targets[AuxHead::EnemyVisible as usize] = f32::from(u8::from(frame.enemy_visible()));
    targets[AuxHead::ObstacleAhead as usize] = f32::from(u8::from(frame.obstacle_ahead));
    if enemy_columns {
        for enemy in &frame.enemies {
            targets[AUX_COUNT + enemy_column(enemy.bearing)] = 1.0;
        }
    }
    targets
}

/// The resource-column targets for `frame` ([`crate::contract::OUTPUT_RESOURCE_LOGITS`]): 1
/// in the column of the pickup nearest the crosshair, if one is in view, 0 elsewhere. Any
/// pickup, needed or not: the head sees the screen alone, and the bot weighs the need by
/// the HUD.
pub fn resource_targets(frame: &FrameInfo) -> [f32; RESOURCE_COLUMNS] {
    let mut targets = [0.0; RESOURCE_COLUMNS];
    if let Some(nearest) = nearest_to_crosshair(frame.resources.iter()) {
        targets[enemy_column(nearest.bearing)] = 1.0;
    }
    targets
}

/// The sighting with the smallest crosshair distance.
pub fn nearest_to_crosshair<'a>(seen: impl Iterator<Item = &'a Sighting>) -> Option<&'a Sighting> {
    seen.min_by(|a, b| a.crosshair_distance.total_cmp(&b.crosshair_distance))
}

/// Depth (of 255) under which the strip ahead counts as a wall. Measured by walking into the
/// walls of `deathmatch.wad`: a wall reads about `1 + 0.13 * d`, with `d` the map units left
/// before the player bumps into it, the same at 160x120 and 320x240. So under 5 means about
/// 30 units, one walking step at frame skip 4.
pub const OBSTACLE_DEPTH: u8 = 5;

/// Players are 16 map units in radius, so another actor this close is ourselves.
pub const OWN_POSITION_TOLERANCE: f64 = 1.0;

/// Smallest D(s) weight of a crucial pixel, at [`DETECTION_RANGE`] and beyond, so far things
/// stay visible.
pub const DETECTION_FLOOR: f32 = 0.25;
/// Depth from which D(s) no longer falls: about 500 map units (see [`OBSTACLE_DEPTH`] for the
/// scale). Labelled sprites in `deathmatch.wad` never read above 63, however far, so a fall
/// over all 255 would leave far and near items almost alike.
pub const DETECTION_RANGE: u8 = 64;

/// D(s) weight of a crucial pixel at `depth`: 1 at depth 0, falling linearly to
/// [`DETECTION_FLOOR`] at [`DETECTION_RANGE`].
pub fn detection_weight(depth: u8) -> f32 {
    let far = f32::from(depth.min(DETECTION_RANGE)) / f32::from(DETECTION_RANGE);
    1.0 - (1.0 - DETECTION_FLOOR) * far
}

impl Frame<'_> {
    fn check(&self) -> Result<()> {
        let len = self.width * self.height;
        if len == 0 {
            return Err(Error::EmptyScreen {
                width: self.width,
                height: self.height,
            });
        }
        for (what, actual) in [
            ("depth buffer", self.depth.len()),
            ("labels buffer", self.labels.len()),
        ] {
            if actual != len {
                return Err(Error::BufferSize {
                    what,
                    expected: len,
                    actual,
                });
            }
        }
        Ok(())
    }

    fn is_self(&self, object: &SeenObject) -> bool {
        self.player_id == Some(object.object_id)
            || self.own_position.is_some_and(|own| {
                own.iter()
                    .zip(&object.position)
                    .all(|(a, b)| (a - b).abs() <= OWN_POSITION_TOLERANCE)
            })
    }

    /// The class of `object` here: ourselves are never an enemy or a resource.
    fn class_of(&self, object: &SeenObject) -> ObjectClass {
        if self.is_self(object) {
            ObjectClass::Other
        } else {
            classify(&object.name, &object.category)
        }
    }

    /// Pixel count and lower median depth of the object's labelled pixels inside its box.
    fn depth_of(&self, object: &SeenObject) -> Option<(usize, u8)> {
        let x0 = (object.x as usize).min(self.width);
        let y0 = (object.y as usize).min(self.height);
        let x1 = (x0 + object.width as usize).min(self.width);
        let y1 = (y0 + object.height as usize).min(self.height);
        let mut histogram = [0usize; 256];
        for y in y0..y1 {
            let row = y * self.width;
            for x in x0..x1 {
                if self.labels[row + x] == object.label_value {
                    histogram[self.depth[row + x] as usize] += 1;
                }
            }
        }
        lower_median(&histogram).map(|depth| (histogram.iter().sum(), depth))
    }

    /// Lower median depth of the strip just below the crosshair: the middle quarter of the
    /// columns, the eighth of the rows under the centre line (lower still, the floor is near).
    fn strip_depth(&self) -> Option<u8> {
        let w = self.width;
        self.eye_level_depth(w * 3 / 8, (w * 5 / 8).max(w * 3 / 8 + 1))
    }

    /// Lower median depth of columns `x0..x1` of the rows [`Frame::strip_depth`] reads.
    fn eye_level_depth(&self, x0: usize, x1: usize) -> Option<u8> {
        let (w, h) = (self.width, self.height);
        let (y0, y1) = (h / 2, h / 2 + (h / 8).max(1));
        let mut histogram = [0usize; 256];
        for y in y0..y1.min(h) {
            for &d in &self.depth[y * w + x0.min(w)..y * w + x1.min(w)] {
                histogram[d as usize] += 1;
            }
        }
        lower_median(&histogram)
    }

    /// The deepest band and the strip ahead ([`OpenWay`]); the band nearer the centre wins a
    /// tie, so a corridor straight on is kept.
    fn open_way(&self) -> Option<OpenWay> {
        let ahead = self.strip_depth()?;
        let w = self.width;
        let band_centre = |band: usize| (band as f32 + 0.5) / WAY_BANDS as f32 - 0.5;
        (0..WAY_BANDS)
            .filter_map(|band| {
                let x0 = w * band / WAY_BANDS;
                let x1 = (w * (band + 1) / WAY_BANDS).max(x0 + 1);
                self.eye_level_depth(x0, x1)
                    .map(|depth| (band_centre(band), depth))
            })
            .max_by(|a, b| a.1.cmp(&b.1).then(b.0.abs().total_cmp(&a.0.abs())))
            .map(|(bearing, depth)| OpenWay {
                bearing,
                depth,
                ahead,
            })
    }
}

fn lower_median(histogram: &[usize; 256]) -> Option<u8> {
    let count: usize = histogram.iter().sum();
    if count == 0 {
        return None;
    }
    let rank = (count - 1) / 2;
    let mut seen = 0;
    for (value, &n) in histogram.iter().enumerate() {
        seen += n;
        if seen > rank {
            return Some(value as u8);
        }
    }
    None
}

/// An enemy must cover 1/this of the screen to count as in view: 20 pixels at 160x120,
/// about 750 map units away for a whole player. Farther ones are a few pixels of the
/// policy's 128x72 input, which the aux heads cannot tell from the walls (they had learnt
/// to see enemies on green walls), and out of the pistol's reach anyway.
pub const MIN_ENEMY_SCREEN_FRACTION: usize = 960;

/// The pixels an enemy must cover on a `width` x `height` screen (at least 1).
pub fn min_enemy_pixels(width: usize, height: usize) -> usize {
    (width * height).div_ceil(MIN_ENEMY_SCREEN_FRACTION).max(1)
}

/// Reads one frame: enemies and resources in view (labels list order) and whether a wall is
/// directly ahead (strip depth under [`OBSTACLE_DEPTH`]). Objects with no visible pixel in
/// the labels buffer are not in view and are left out, and so are enemies smaller than
/// [`min_enemy_pixels`].
pub fn perceive(frame: &Frame) -> Result<FrameInfo> {
    frame.check()?;
    let centre = (frame.width as f32 / 2.0, frame.height as f32 / 2.0);
    let diagonal = (frame.width as f32).hypot(frame.height as f32);
    let open_way = frame.open_way();
    let mut info = FrameInfo {
        obstacle_ahead: open_way.is_some_and(|way| way.ahead < OBSTACLE_DEPTH),
        open_way,
        ..FrameInfo::default()
    };
    for object in frame.objects {
        let class = frame.class_of(object);
        if class == ObjectClass::Other {
            continue;
        }
        let Some((pixels, depth)) = frame.depth_of(object) else {
            continue;
        };
        if class == ObjectClass::Enemy && pixels < min_enemy_pixels(frame.width, frame.height) {
            continue;
        }
        let bx = object.x as f32 + object.width as f32 / 2.0;
        let by = object.y as f32 + object.height as f32 / 2.0;
        let sighting = Sighting {
            object_id: object.object_id,
            class,
            crosshair_distance: (bx - centre.0).hypot(by - centre.1) / diagonal,
            bearing: (bx - centre.0) / frame.width as f32,
            depth,
            pixels,
        };
        if class == ObjectClass::Enemy {
            info.enemies.push(sighting);
        } else {
            info.resources.push(sighting);
        }
    }
    Ok(info)
}

/// The source pixel under the centre of output pixel `out` when `src_len` pixels are
/// resampled to `out_len` (nearest neighbour, along one axis).
pub fn nearest_source(out: usize, out_len: usize, src_len: usize) -> usize {
    ((2 * out + 1) * src_len / (2 * out_len)).min(src_len.saturating_sub(1))
}

/// Writes D(s) at the policy's resolution (`SCREEN_HEIGHT x SCREEN_WIDTH`, row-major), so the
/// trainer can form D(s)·s on the policy's screen input. A pixel of an enemy, weapon, ammo,
/// health or armor weighs [`detection_weight`] of its depth (closer matters more); every other
/// pixel weighs 0. Each output pixel samples the source
/// pixel under its centre (nearest neighbour), which keeps labels crisp.
pub fn depth_detection_map(frame: &Frame, out: &mut [f32]) -> Result<()> {
    frame.check()?;
    if out.len() != SCREEN_HEIGHT * SCREEN_WIDTH {
        return Err(Error::BufferSize {
            what: "depth-detection map",
            expected: SCREEN_HEIGHT * SCREEN_WIDTH,
            actual: out.len(),
        });
    }
    let mut crucial = [false; 256];
    for object in frame.objects {
        if frame.class_of(object) != ObjectClass::Other {
            crucial[object.label_value as usize] = true;
        }
    }
    for (oy, row) in out.chunks_exact_mut(SCREEN_WIDTH).enumerate() {
        let sy = nearest_source(oy, SCREEN_HEIGHT, frame.height);
        for (ox, weight) in row.iter_mut().enumerate() {
            let sx = nearest_source(ox, SCREEN_WIDTH, frame.width);
            let at = sy * frame.width + sx;
            *weight = if crucial[frame.labels[at] as usize] {
                detection_weight(frame.depth[at])
            } else {
                0.0
            };
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 8;
    const H: usize = 6;

    fn object(id: u32, name: &str, value: u8, bbox: [u32; 4]) -> SeenObject {
        SeenObject {
            object_id: id,
            name: name.to_string(),
            category: String::new(),
            label_value: value,
            x: bbox[0],
            y: bbox[1],
            width: bbox[2],
            height: bbox[3],
            position: [id as f64 * 100.0, 0.0, 0.0],
        }
    }

    /// An 8x6 frame: an enemy (label 1) in a 2x2 box at (1,1) with depths 10, 20, 30, 200; a
    /// medikit (label 2) at (6,4) depth 50; ourselves (label 3) at (5,0); a corpse (label 4)
    /// at (0,5); a clip listed but hidden (label 5, no pixels). Everything else is depth 255.
    struct Scene {
        depth: Vec<u8>,
        labels: Vec<u8>,
        objects: Vec<SeenObject>,
    }

    fn scene() -> Scene {
        let mut depth = vec![255u8; W * H];
        let mut labels = vec![0u8; W * H];
        for (x, y, d) in [(1, 1, 10), (2, 1, 20), (1, 2, 30), (2, 2, 200)] {
            depth[y * W + x] = d;
            labels[y * W + x] = 1;
        }
        depth[4 * W + 6] = 50;
        labels[4 * W + 6] = 2;
        labels[5] = 3;
        depth[5] = 5;
        labels[5 * W] = 4;
        let objects = vec![
            object(7, "DoomPlayer", 1, [1, 1, 2, 2]),
            object(8, "Medikit", 2, [6, 4, 1, 1]),
            object(9, "DoomPlayer", 3, [5, 0, 1, 1]),
            object(10, "DeadDoomPlayer", 4, [0, 5, 1, 1]),
            object(11, "Clip", 5, [3, 3, 1, 1]),
        ];
        Scene {
            depth,
            labels,
            objects,
        }
    }

    fn frame(scene: &Scene) -> Frame<'_> {
        Frame {
            width: W,
            height: H,
            depth: &scene.depth,
            labels: &scene.labels,
            objects: &scene.objects,
            player_id: Some(9),
            own_position: None,
        }
    }

    #[test]
    fn a_band_of_rows_sees_the_objects_in_it_as_the_whole_frame_does() {
        let scene = scene();
        let whole = perceive(&frame(&scene)).unwrap();
        // Rows 1..3: the enemy's whole box, not the medikit on row 4.
        let view = (1, 2);
        let objects: Vec<SeenObject> = scene
            .objects
            .iter()
            .map(|o| o.clone().in_band(view))
            .collect();
        assert_eq!((objects[0].y, objects[0].height), (0, 2));
        assert_eq!(objects[1].height, 0);
        let banded = Frame {
            height: 2,
            depth: &scene.depth[W..3 * W],
            labels: &scene.labels[W..3 * W],
            objects: &objects,
            ..frame(&scene)
        };
        let seen = perceive(&banded).unwrap();
        assert_eq!(seen.enemies.len(), 1);
        assert_eq!(seen.enemies[0].pixels, whole.enemies[0].pixels);
        assert_eq!(seen.enemies[0].depth, whole.enemies[0].depth);
        assert_eq!(seen.enemies[0].bearing, whole.enemies[0].bearing);
        assert!(seen.resources.is_empty() && !whole.resources.is_empty());
        // A box reaching across the band's edge keeps its part inside.
        let tall = object(7, "DoomPlayer", 1, [1, 0, 2, 6]).in_band((2, 3));
        assert_eq!((tall.y, tall.height), (0, 3));
    }

    #[test]
    fn a_box_at_half_scale_holds_the_kept_pixels_it_held() {
        // Engine columns 3..8 hold kept pixels 4 and 6: half-scale columns 2 and 3.
        let half = object(7, "DoomPlayer", 1, [3, 1, 5, 2]).at_scale(2);
        assert_eq!((half.x, half.width, half.y, half.height), (2, 2, 1, 1));
        // A box between two kept pixels holds none.
        let thin = object(7, "DoomPlayer", 1, [3, 3, 1, 1]).at_scale(2);
        assert_eq!((thin.width, thin.height), (0, 0));
        let same = object(7, "DoomPlayer", 1, [3, 1, 5, 2]);
        assert_eq!(same.clone().at_scale(1), same);
    }

    #[test]
    fn names_classify_into_game_roles() {
        assert_eq!(classify("DoomPlayer", ""), ObjectClass::Enemy);
        assert_eq!(classify("cacodemon", ""), ObjectClass::Enemy);
        assert_eq!(classify("SuperShotgun", ""), ObjectClass::Weapon);
        assert_eq!(classify("BFG9000", ""), ObjectClass::Weapon);
        assert_eq!(classify("CellPack", ""), ObjectClass::Ammo);
        assert_eq!(classify("Backpack", ""), ObjectClass::Ammo);
        assert_eq!(classify("Stimpack", ""), ObjectClass::Health);
        assert_eq!(classify("Soulsphere", ""), ObjectClass::Health);
        assert_eq!(classify("GreenArmor", ""), ObjectClass::Armor);
        assert_eq!(classify("DeadDoomPlayer", ""), ObjectClass::Other);
        assert_eq!(classify("BulletPuff", ""), ObjectClass::Other);
        // Categories: ourselves and corpses are never enemies; unknown names fall back.
        assert_eq!(classify("DoomPlayer", "Self"), ObjectClass::Other);
        assert_eq!(classify("Medikit", "Gore"), ObjectClass::Other);
        assert_eq!(classify("MarineChainsawVzd", "Monster"), ObjectClass::Enemy);
        assert_eq!(classify("CustomMedikit", "Health"), ObjectClass::Health);
        assert_eq!(classify("TechLamp", "LightSource"), ObjectClass::Other);
        assert!(ObjectClass::Ammo.is_resource() && !ObjectClass::Enemy.is_resource());
    }

    #[test]
    fn perceive_finds_enemies_and_resources_but_not_ourselves() {
        let s = scene();
        let info = perceive(&frame(&s)).unwrap();
        assert_eq!(info.enemies.len(), 1);
        let enemy = info.enemies[0];
        assert_eq!((enemy.object_id, enemy.pixels), (7, 4));
        // Lower median of 10, 20, 30, 200.
        assert_eq!(enemy.depth, 20);
        // Box centre (2, 2), screen centre (4, 3): sqrt(5) / sqrt(100).
        assert!((enemy.crosshair_distance - 5f32.sqrt() / 10.0).abs() < 1e-6);
        // Two pixels left of the centre column, of 8.
        assert!((enemy.bearing + 0.25).abs() < 1e-6);
        assert_eq!(info.resources.len(), 1, "the hidden clip is not in view");
        assert_eq!(info.resources[0].class, ObjectClass::Health);
        assert_eq!(info.resources[0].depth, 50);
        assert!(info.enemy_visible() && info.sees(ObjectClass::Health));
        assert!(!info.sees(ObjectClass::Ammo));
        assert!(!info.obstacle_ahead);
    }

    #[test]
    fn own_player_is_recognised_by_position_too() {
        let s = scene();
        let mut f = frame(&s);
        f.player_id = None;
        assert_eq!(perceive(&f).unwrap().enemies.len(), 2);
        f.own_position = Some([900.0, 0.5, 0.0]);
        assert_eq!(perceive(&f).unwrap().enemies.len(), 1);
    }

    #[test]
    fn a_near_wall_in_the_strip_ahead_is_an_obstacle() {
        // The strip of an 8x6 frame is columns 3..5 of row 3.
        let mut s = scene();
        s.depth[3 * W + 3] = OBSTACLE_DEPTH - 1;
        s.depth[3 * W + 4] = OBSTACLE_DEPTH - 1;
        assert!(perceive(&frame(&s)).unwrap().obstacle_ahead);
        s.depth[3 * W + 4] = OBSTACLE_DEPTH;
        // The lower median of one pixel under and one at the threshold is under: blocked.
        assert!(perceive(&frame(&s)).unwrap().obstacle_ahead);
        s.depth[3 * W + 3] = OBSTACLE_DEPTH;
        assert!(!perceive(&frame(&s)).unwrap().obstacle_ahead);
    }

    #[test]
    fn the_open_way_is_the_deepest_band_at_eye_level() {
        // At 8x6 each band is one column of row 3.
        let mut s = scene();
        s.depth[3 * W..4 * W].copy_from_slice(&[10, 10, 30, 8, 8, 20, 60, 10]);
        let way = perceive(&frame(&s)).unwrap().open_way.unwrap();
        assert_eq!((way.depth, way.ahead), (60, 8));
        assert!((way.bearing - 0.3125).abs() < 1e-6, "{way:?}");
        assert!(way.beckons());
        // A tie goes to the band nearer the centre; an open strip ahead needs no turn.
        s.depth[3 * W..4 * W].copy_from_slice(&[90, 10, 30, 60, 90, 20, 60, 10]);
        let way = perceive(&frame(&s)).unwrap().open_way.unwrap();
        assert_eq!((way.depth, way.ahead), (90, 60));
        assert!((way.bearing - 0.0625).abs() < 1e-6, "{way:?}");
        assert!(!way.beckons());
        // Not twice as far: not worth the turn.
        let way = OpenWay {
            bearing: -0.4,
            depth: 30,
            ahead: 16,
        };
        assert!(!way.beckons());
    }

    #[test]
    fn detection_map_weights_crucial_pixels_by_nearness() {
        let s = scene();
        let mut map = vec![-1.0; SCREEN_HEIGHT * SCREEN_WIDTH];
        depth_detection_map(&frame(&s), &mut map).unwrap();
        // 8x6 -> 128x72: source x = (2ox+1)*8/256, y = (2oy+1)*6/144, so source pixel (1,1)
        // covers outputs x 16..32, y 12..24.
        let at = |ox: usize, oy: usize| map[oy * SCREEN_WIDTH + ox];
        assert!((at(16, 12) - (1.0 - 0.75 * 10.0 / 64.0)).abs() < 1e-6);
        assert_eq!(at(47, 35), DETECTION_FLOOR, "depth 200 is past the range");
        assert!((at(100, 50) - (1.0 - 0.75 * 50.0 / 64.0)).abs() < 1e-6);
        assert_eq!(at(90, 5), 0.0, "ourselves");
        assert_eq!(at(5, 65), 0.0, "a corpse");
        assert_eq!(at(64, 40), 0.0, "background");
        let lit = map.iter().filter(|&&v| v > 0.0).count();
        assert_eq!(lit, 5 * 16 * 12);
    }

    #[test]
    fn detection_weight_falls_with_depth_to_its_floor() {
        assert_eq!(detection_weight(0), 1.0);
        assert!((detection_weight(32) - 0.625).abs() < 1e-6);
        assert_eq!(detection_weight(DETECTION_RANGE), DETECTION_FLOOR);
        assert_eq!(detection_weight(255), DETECTION_FLOOR);
    }

    #[test]
    fn mismatched_buffers_are_refused() {
        let s = scene();
        let mut f = frame(&s);
        f.depth = &s.depth[1..];
        assert!(matches!(perceive(&f), Err(Error::BufferSize { .. })));
        let mut small = vec![0.0; 10];
        assert!(depth_detection_map(&frame(&s), &mut small).is_err());
    }

    #[test]
    fn enemies_too_small_to_make_out_are_not_in_view() {
        let (w, h) = (160, 120);
        assert_eq!(min_enemy_pixels(w, h), 20);
        assert_eq!(min_enemy_pixels(8, 6), 1);
        // A 4x4 enemy (16 pixels) and a 5x4 one (20), both players, on a 160x120 screen.
        let mut labels = vec![0u8; w * h];
        for (value, x0) in [(1u8, 10usize), (2, 100)] {
            let wide = if value == 1 { 4 } else { 5 };
            for y in 50..54 {
                for x in x0..x0 + wide {
                    labels[y * w + x] = value;
                }
            }
        }
        let depth = vec![30u8; w * h];
        let objects = [
            object(1, "DoomPlayer", 1, [10, 50, 4, 4]),
            object(2, "DoomPlayer", 2, [100, 50, 5, 4]),
        ];
        let info = perceive(&Frame {
            width: w,
            height: h,
            depth: &depth,
            labels: &labels,
            objects: &objects,
            player_id: Some(9),
            own_position: None,
        })
        .unwrap();
        let seen: Vec<u32> = info.enemies.iter().map(|e| e.object_id).collect();
        assert_eq!(seen, [2]);
    }

    fn enemy_at(bearing: f32, crosshair_distance: f32) -> Sighting {
        Sighting {
            object_id: 1,
            class: ObjectClass::Enemy,
            crosshair_distance,
            bearing,
            depth: 20,
            pixels: 40,
        }
    }

    #[test]
    fn enemy_columns_split_the_screen_in_twelfths() {
        assert_eq!(enemy_column(-0.5), 0);
        assert_eq!(enemy_column(-0.7), 0, "clamped on the left");
        assert_eq!(enemy_column(-0.01), 5);
        assert_eq!(enemy_column(0.0), 6);
        assert_eq!(enemy_column(0.49), 11);
        assert_eq!(enemy_column(0.6), 11, "clamped on the right");
        for column in 0..ENEMY_COLUMNS {
            assert_eq!(enemy_column(column_bearing(column)), column);
        }
        assert!((column_bearing(6) - 1.0 / 24.0).abs() < 1e-6);
    }

    #[test]
    fn aux_targets_mark_flags_then_each_enemy_column() {
        let frame = FrameInfo {
            enemies: vec![enemy_at(-0.3, 0.3), enemy_at(0.02, 0.02)],
            obstacle_ahead: true,
            ..FrameInfo::default()
        };
        assert_eq!(aux_targets(&frame, false), [1.0, 1.0]);
        let with = aux_targets(&frame, true);
        assert_eq!(with.len(), AUX_COUNT + ENEMY_COLUMNS);
        let lit: Vec<usize> = (0..ENEMY_COLUMNS)
            .filter(|&c| with[AUX_COUNT + c] == 1.0)
            .collect();
        assert_eq!(lit, [2, 6]);
        assert_eq!(frame.target_enemy().unwrap().bearing, 0.02);
        assert_eq!(aim_column(&with[AUX_COUNT..], 0.5), Some(6));
        let mut logits = vec![-3.0; ENEMY_COLUMNS];
        assert_eq!(aim_column(&logits, 0.0), None);
        logits[0] = 0.5;
        assert_eq!(aim_column(&logits, 0.0), Some(0));
        logits[9] = 1.5;
        assert_eq!(aim_column(&logits, 0.0), Some(9), "the surest");
        logits[4] = 1.5;
        assert_eq!(
            aim_column(&logits, 0.0),
            Some(4),
            "of two as sure, the nearer the centre"
        );
        assert_eq!(aim_class(&with[AUX_COUNT..]), 7);
        assert_eq!(aim_class(&[0.0; ENEMY_COLUMNS]), 0);
        let empty = aux_targets(&FrameInfo::default(), true);
        assert!(empty.iter().all(|&t| t == 0.0));
    }

    #[test]
    fn resource_targets_mark_the_pickup_nearest_the_crosshair() {
        let pickup = |class, bearing: f32| Sighting {
            class,
            ..enemy_at(bearing, bearing.abs())
        };
        let mut frame = FrameInfo {
            enemies: vec![enemy_at(0.0, 0.0)],
            ..FrameInfo::default()
        };
        assert_eq!(
            resource_targets(&frame),
            [0.0; RESOURCE_COLUMNS],
            "enemies are none"
        );
        frame.resources = vec![
            pickup(ObjectClass::Weapon, 0.4),
            pickup(ObjectClass::Ammo, -0.2),
        ];
        let targets = resource_targets(&frame);
        assert_eq!(targets.iter().sum::<f32>(), 1.0);
        assert_eq!(targets[enemy_column(-0.2)], 1.0);
        assert_eq!(aim_class(&targets), 1 + enemy_column(-0.2) as u32);
    }

    #[test]
    fn the_aim_bearing_lies_between_columns_as_their_scores_split() {
        let mut logits = vec![-6.0; ENEMY_COLUMNS];
        assert_eq!(aim_bearing(&logits, 0.0), None);
        // One column alone: its centre.
        logits[6] = 4.0;
        let alone = aim_bearing(&logits, 0.0).unwrap();
        assert!((alone - column_bearing(6)).abs() < 1e-3, "{alone}");
        // Two as sure: the line between them, the crosshair for 5 and 6.
        logits[5] = 4.0;
        assert!(aim_bearing(&logits, 0.0).unwrap().abs() < 1e-4);
        // Leaning to one: within its column, on the other's side of its centre.
        logits[5] = 3.0;
        let leaning = aim_bearing(&logits, 0.0).unwrap();
        assert!(leaning > 0.0 && leaning < column_bearing(6), "{leaning}");
        assert_eq!(enemy_column(leaning), 6);
        // Columns beyond the neighbours (another enemy) pull nothing.
        logits[5] = -6.0;
        logits[9] = 3.9;
        let far = aim_bearing(&logits, 0.0).unwrap();
        assert!((far - column_bearing(6)).abs() < 1e-3, "{far}");
        // At the screen's edge the neighbour on one side is all there is.
        let mut edge = vec![-6.0; ENEMY_COLUMNS];
        edge[0] = 2.0;
        edge[1] = 2.0;
        let between = aim_bearing(&edge, 0.0).unwrap();
        assert!((between - (column_bearing(0) + column_bearing(1)) / 2.0).abs() < 1e-4);
    }

    #[test]
    fn mirrored_targets_are_the_targets_of_the_mirrored_view() {
        let frame = |sign: f32| FrameInfo {
            enemies: vec![enemy_at(sign * -0.3, 0.3), enemy_at(sign * 0.1, 0.1)],
            obstacle_ahead: true,
            ..FrameInfo::default()
        };
        let (view, mirrored) = (
            aux_targets(&frame(1.0), true),
            aux_targets(&frame(-1.0), true),
        );
        assert_ne!(view, mirrored);
        let mut aux = view.clone();
        mirror_aux(&mut aux);
        assert_eq!(aux, mirrored);
        mirror_aux(&mut aux);
        assert_eq!(aux, view);
        // Without columns there is nothing to swap.
        let mut flags = [1.0, 0.0];
        mirror_aux(&mut flags);
        assert_eq!(flags, [1.0, 0.0]);
    }
}
