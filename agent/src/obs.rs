//! Observation preprocessing: the engine's screen buffer becomes the policy's `screen` input
//! and the HUD game variables become its `hud` input.

use crate::contract::{ScreenSource, HUD_DIM, SCREEN_CHANNELS, SCREEN_HEIGHT, SCREEN_WIDTH};
use crate::{Error, Result};
use std::borrow::Cow;
use vizdoom::{GameVariable, ScreenFormat};

/// Length of one policy screen: CHW f32, `3 x 72 x 128`.
pub const SCREEN_LEN: usize = SCREEN_CHANNELS * SCREEN_HEIGHT * SCREEN_WIDTH;
const PLANE: usize = SCREEN_HEIGHT * SCREEN_WIDTH;

/// Source pixels one output pixel covers along one axis. Interior pixels count fully, the two
/// edge pixels by the fraction of them inside the output pixel's footprint.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Span {
    first: usize,
    last: usize,
    first_weight: f32,
    last_weight: f32,
}

impl Span {
    fn weight(&self, index: usize) -> f32 {
        if index == self.first {
            self.first_weight
        } else if index == self.last {
            self.last_weight
        } else {
            1.0
        }
    }
}

/// Footprints of `N` output pixels over `source` input pixels; weights are in source pixels,
/// so each span's weights sum to `source / N`.
fn spans<const N: usize>(source: usize) -> [Span; N] {
    let mut out = [Span::default(); N];
    for (i, span) in out.iter_mut().enumerate() {
        // Integer products first, so integer ratios (256 -> 128) are exact.
        let start = (i * source) as f64 / N as f64;
        let end = ((i + 1) * source) as f64 / N as f64;
        let first = (start.floor() as usize).min(source - 1);
        let last = (end.ceil() as usize)
            .saturating_sub(1)
            .clamp(first, source - 1);
        *span = if first == last {
            Span {
                first,
                last,
                first_weight: (end - start) as f32,
                last_weight: (end - start) as f32,
            }
        } else {
            Span {
                first,
                last,
                first_weight: ((first + 1) as f64 - start) as f32,
                last_weight: (end - last as f64) as f32,
            }
        };
    }
    out
}

/// Widest screen row [`screen_to_input`] takes, in bytes: ViZDoom's widest resolution
/// (1920) times three channels.
pub const MAX_ROW_BYTES: usize = 1920 * 3;

/// Area-average resampling of an interleaved 8-bit image, separably and vertical pass
/// first: the source rows under each output row's footprint are summed, weighted, into one
/// row of floats (contiguous, so it vectorises), and that row is then averaged horizontally
/// into the three output planes. Each source row is read once per output row it touches
/// and the horizontal work runs on 72 rows instead of the source's 120. `STRIDE` bytes per
/// pixel and the byte offsets of red, green and blue are constants so each format gets its
/// own tight loop.
fn resample<const STRIDE: usize, const R: usize, const G: usize, const B: usize>(
    pixels: &[u8],
    width: usize,
    height: usize,
    out: &mut [f32],
) {
    let cols = spans::<SCREEN_WIDTH>(width);
    let rows = spans::<SCREEN_HEIGHT>(height);
    // Weights are in source pixels: scale back to a mean, and bytes to [0, 1].
    let norm = (SCREEN_WIDTH * SCREEN_HEIGHT) as f32 / (width * height) as f32 / 255.0;
    let row_bytes = width * STRIDE;
    let mut line = [0f32; MAX_ROW_BYTES];
    let line = &mut line[..row_bytes];
    for (oy, span) in rows.iter().enumerate() {
        line.fill(0.0);
        for sy in span.first..=span.last {
            let weight = span.weight(sy) * norm;
            let row = &pixels[sy * row_bytes..(sy + 1) * row_bytes];
            for (acc, &byte) in line.iter_mut().zip(row) {
                *acc += weight * f32::from(byte);
            }
        }
        let at = oy * SCREEN_WIDTH;
        for (x, span) in cols.iter().enumerate() {
            let px = |i: usize| &line[i * STRIDE..(i + 1) * STRIDE];
            let (first, last) = (px(span.first), px(span.last));
            let mut sum = [R, G, B].map(|c| first[c] * span.first_weight);
            if span.last > span.first {
                for i in span.first + 1..span.last {
                    let inner = px(i);
                    for (s, c) in sum.iter_mut().zip([R, G, B]) {
                        *s += inner[c];
                    }
                }
                for (s, c) in sum.iter_mut().zip([R, G, B]) {
                    *s += last[c] * span.last_weight;
                }
            }
            for (plane, value) in sum.into_iter().enumerate() {
                out[plane * PLANE + at + x] = value;
            }
        }
    }
}

/// Writes the policy's screen input (RGB, CHW, `[0, 1]`, 128x72) for one engine screen buffer.
///
/// Resizing is an exact area average (box filter with fractional edge coverage): each output
/// pixel is the mean of the source area it covers, so thin details (a far enemy) are blended in
/// rather than skipped when shrinking the usual 160x120 to 128x72. The aspect ratio is not
/// kept: the whole view is squeezed, the same way in training and play. About 30 us per
/// 160x120 RGB24 frame on one core.
/// Accepts interleaved RGB24 and BGR24, and GRAY8 (copied to all three channels).
/// Allocates nothing: it runs once per environment step.
pub fn screen_to_input(
    pixels: &[u8],
    width: usize,
    height: usize,
    format: ScreenFormat,
    out: &mut [f32],
) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(Error::EmptyScreen { width, height });
    }
    let channels = match format {
        ScreenFormat::Rgb24 | ScreenFormat::Bgr24 | ScreenFormat::Gray8 => format.channels(),
        other => return Err(Error::UnsupportedFormat(other.name().to_string())),
    };
    check_len("screen buffer", width * height * channels, pixels.len())?;
    if width * channels > MAX_ROW_BYTES {
        return Err(Error::ScreenTooWide {
            width,
            max: MAX_ROW_BYTES / channels,
        });
    }
    check_len("screen input", SCREEN_LEN, out.len())?;
    match format {
        ScreenFormat::Rgb24 => resample::<3, 0, 1, 2>(pixels, width, height, out),
        ScreenFormat::Bgr24 => resample::<3, 2, 1, 0>(pixels, width, height, out),
        _ => resample::<1, 0, 0, 0>(pixels, width, height, out),
    }
    Ok(())
}

/// Rows `top..top + count` of a row-major engine buffer (screen, depth or labels) whose rows
/// are `row_len` values long: the band that a card's `rows` let the policy see
/// (`ScreenSource::view`), handed on as a whole buffer of `count` rows.
pub fn band<T>(buffer: &[T], row_len: usize, (top, count): (usize, usize)) -> Result<&[T]> {
    buffer
        .get(top * row_len..(top + count) * row_len)
        .ok_or(Error::BandOutside {
            top,
            bottom: top + count,
            height: buffer.len() / row_len.max(1),
        })
}

/// Appends the left-right mirror image of a CHW screen (rows of `width` values, bytes or
/// floats: [`SCREEN_WIDTH`] for the `screen` input) to `out`.
pub fn extend_mirrored<T: Copy>(out: &mut Vec<T>, screen: &[T], width: usize) {
    for row in screen.chunks_exact(width) {
        out.extend(row.iter().rev());
    }
}

/// Every `scale`-th pixel of every `scale`-th row of a row-major buffer whose rows are
/// `width` pixels of `channels` values: what the engine shows at `1/scale` of the
/// resolution, which renders each pixel from one point of the scene too. The buffer
/// itself where `scale` is 1.
pub fn subsampled<T: Copy>(
    buffer: &[T],
    width: usize,
    channels: usize,
    scale: usize,
) -> Cow<'_, [T]> {
    if scale <= 1 {
        return Cow::Borrowed(buffer);
    }
    let row_len = width * channels;
    let mut out = Vec::with_capacity(buffer.len() / (scale * scale));
    for row in buffer.chunks_exact(row_len).step_by(scale) {
        for pixel in row.chunks_exact(channels).step_by(scale) {
            out.extend_from_slice(pixel);
        }
    }
    Cow::Owned(out)
}

/// Writes a band of engine rows at full resolution as CHW RGB in [0, 1] (the
/// `fine_screen` input): `pixels` is the engine's interleaved screen, `width` pixels a row,
/// and `view` the band's first row and count ([`FineScreen::engine_view`]).
///
/// [`FineScreen::engine_view`]: crate::contract::FineScreen::engine_view
pub fn fine_to_input(
    pixels: &[u8],
    width: usize,
    format: ScreenFormat,
    view: (usize, usize),
    out: &mut [f32],
) -> Result<()> {
    let (r, g, b) = match format {
        ScreenFormat::Rgb24 => (0, 1, 2),
        ScreenFormat::Bgr24 => (2, 1, 0),
        ScreenFormat::Gray8 => (0, 0, 0),
        other => return Err(Error::UnsupportedFormat(other.name().to_string())),
    };
    let channels = format.channels();
    let band = band(pixels, width * channels, view)?;
    let plane = width * view.1;
    check_len("fine screen input", SCREEN_CHANNELS * plane, out.len())?;
    let (reds, rest) = out.split_at_mut(plane);
    let (greens, blues) = rest.split_at_mut(plane);
    for (i, pixel) in band.chunks_exact(channels).enumerate() {
        reds[i] = f32::from(pixel[r]) / 255.0;
        greens[i] = f32::from(pixel[g]) / 255.0;
        blues[i] = f32::from(pixel[b]) / 255.0;
    }
    Ok(())
}

/// A model's screen inputs from the engine's screen, as its card's [`ScreenSource`] says:
/// the `screen` input from the source's band of every `fine.scale`-th pixel, and the
/// `fine_screen` input, where the source has one, from the engine's own pixels.
#[derive(Debug, Clone)]
pub struct ScreenReader {
    /// The source's width, and its band's first row and count.
    width: usize,
    view: (usize, usize),
    scale: usize,
    /// The fine screen's engine rows, first and count.
    fine: Option<(usize, usize)>,
    format: ScreenFormat,
}

impl ScreenReader {
    pub fn new(source: &ScreenSource, format: ScreenFormat) -> ScreenReader {
        ScreenReader {
            width: source.width as usize,
            view: source.view(),
            scale: source.fine.map_or(1, |f| f.scale as usize),
            fine: source.fine.map(|f| f.engine_view()),
            format,
        }
    }

    /// Values of the `fine_screen` input (0 without one).
    pub fn fine_len(&self) -> usize {
        self.fine.map_or(0, |(_, rows)| {
            SCREEN_CHANNELS * rows * self.width * self.scale
        })
    }

    /// Engine pixels a row, and the scale of the engine's screen to the source's.
    pub fn engine_width(&self) -> usize {
        self.width * self.scale
    }

    pub fn scale(&self) -> usize {
        self.scale
    }

    /// Writes the `screen` input ([`SCREEN_LEN`] values) and, with a fine screen, the
    /// `fine_screen` input ([`ScreenReader::fine_len`] values) from the engine's screen.
    pub fn read(&self, engine: &[u8], screen: &mut [f32], fine: &mut [f32]) -> Result<()> {
        let channels = self.format.channels();
        let source = subsampled(engine, self.engine_width(), channels, self.scale);
        let pixels = band(&source, self.width * channels, self.view)?;
        screen_to_input(pixels, self.width, self.view.1, self.format, screen)?;
        match self.fine {
            Some(view) => fine_to_input(engine, self.engine_width(), self.format, view, fine),
            None => check_len("fine screen input", 0, fine.len()),
        }
    }
}

/// The `screen` input of a model that stacks `frames` decisions' frames
/// (`contract::screen_shape`), kept from one decision to the next: this decision's frame
/// first, then the one before, whatever came between (a death, a respawn). The first
/// decision has no frame before it and sees its own in every place.
#[derive(Debug, Clone)]
pub struct ScreenStack {
    input: Vec<f32>,
    filled: bool,
}

impl ScreenStack {
    pub fn new(frames: u32) -> ScreenStack {
        ScreenStack {
            input: vec![0.0; frames as usize * SCREEN_LEN],
            filled: false,
        }
    }

    /// The input for a decision whose own frame is `screen` ([`SCREEN_LEN`] values).
    pub fn push(&mut self, screen: &[f32]) -> Result<&[f32]> {
        check_len("screen frame", SCREEN_LEN, screen.len())?;
        if self.filled {
            // Each older frame moves one place back; the oldest drops out.
            let len = self.input.len();
            self.input.copy_within(..len - SCREEN_LEN, SCREEN_LEN);
            self.input[..SCREEN_LEN].copy_from_slice(screen);
        } else {
            for place in self.input.chunks_exact_mut(SCREEN_LEN) {
                place.copy_from_slice(screen);
            }
            self.filled = true;
        }
        Ok(&self.input)
    }
}

fn check_len(what: &'static str, expected: usize, actual: usize) -> Result<()> {
    if expected == actual {
        Ok(())
    } else {
        Err(Error::BufferSize {
            what,
            expected,
            actual,
        })
    }
}

/// The game variables shown on Doom's deathmatch status bar, in `hud` input order.
///
/// ViZDoom's `AMMOn` is the ammo of the first weapon in slot n (ViZDoom's `VIZ_CheckSlotAmmo`),
/// and Doom's slots are 1 fist/chainsaw, 2 pistol, 3 shotgun/super shotgun, 4 chaingun,
/// 5 rocket launcher, 6 plasma rifle, 7 BFG. So bullets are AMMO2 (AMMO4 repeats them), shells
/// AMMO3, rockets AMMO5 and cells AMMO6 (AMMO7 repeats them). `WEAPONn` counts the weapons
/// owned in slot n. The 16th entry is the frag count, which Doom's deathmatch status bar shows
/// in place of the single-player ARMS panel.
pub const HUD_VARIABLES: [GameVariable; HUD_DIM] = [
    GameVariable::Health,
    GameVariable::Armor,
    GameVariable::SelectedWeapon,
    GameVariable::SelectedWeaponAmmo,
    GameVariable::Ammo2,
    GameVariable::Ammo3,
    GameVariable::Ammo5,
    GameVariable::Ammo6,
    GameVariable::Weapon1,
    GameVariable::Weapon2,
    GameVariable::Weapon3,
    GameVariable::Weapon4,
    GameVariable::Weapon5,
    GameVariable::Weapon6,
    GameVariable::Weapon7,
    GameVariable::Fragcount,
];

/// Health at or above which healing is wasted (Doom's normal maximum).
pub const FULL_HEALTH: i32 = 100;
/// Doom's ammo capacities without a backpack: bullets, shells, rockets, cells.
pub const AMMO_CAPACITY: [i32; 4] = [200, 50, 50, 300];
/// Frags that map to a feature of 1; the feature is clamped to [-1, 1].
pub const FRAG_SCALE: f32 = 100.0;
/// Weapon slots a player can own (`SELECT_WEAPON1..7`).
pub const WEAPON_SLOTS: usize = 7;

/// The four ammo types of Doom, in [`AMMO_CAPACITY`] order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AmmoKind {
    Bullets = 0,
    Shells = 1,
    Rockets = 2,
    Cells = 3,
}

impl AmmoKind {
    /// The ammo a weapon slot fires; `None` for the fist/chainsaw slot and unknown slots.
    pub fn for_slot(slot: usize) -> Option<AmmoKind> {
        match slot {
            2 | 4 => Some(AmmoKind::Bullets),
            3 => Some(AmmoKind::Shells),
            5 => Some(AmmoKind::Rockets),
            6 | 7 => Some(AmmoKind::Cells),
            _ => None,
        }
    }

    pub fn capacity(self) -> i32 {
        AMMO_CAPACITY[self as usize]
    }
}

/// The status bar, parsed from game variables in [`HUD_VARIABLES`] order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Hud {
    pub health: i32,
    pub armor: i32,
    /// Slot of the weapon in hand, -1 when none.
    pub selected_weapon: i32,
    pub selected_weapon_ammo: i32,
    /// Bullets, shells, rockets, cells, in [`AmmoKind`] order.
    pub ammo: [i32; 4],
    /// Weapons owned in slots 1..=7 (index 0 is slot 1).
    pub weapons: [i32; WEAPON_SLOTS],
    pub frags: i32,
}

impl Hud {
    /// Parses game variable values given in [`HUD_VARIABLES`] order.
    pub fn from_values(values: &[f64]) -> Result<Hud> {
        check_len("HUD variables", HUD_VARIABLES.len(), values.len())?;
        // Game variables are integers the engine hands over as doubles.
        let at = |i: usize| values[i].round() as i32;
        let mut weapons = [0; WEAPON_SLOTS];
        for (slot, owned) in weapons.iter_mut().enumerate() {
            *owned = at(8 + slot);
        }
        Ok(Hud {
            health: at(0),
            armor: at(1),
            selected_weapon: at(2),
            selected_weapon_ammo: at(3),
            ammo: [at(4), at(5), at(6), at(7)],
            weapons,
            frags: at(15),
        })
    }

    /// Whether a weapon is owned in `slot` (1..=7).
    pub fn owns(&self, slot: usize) -> bool {
        (1..=WEAPON_SLOTS).contains(&slot) && self.weapons[slot - 1] > 0
    }

    /// Ammo left for the weapon in `slot`; `None` when the slot needs none (fist, chainsaw).
    pub fn ammo_for_slot(&self, slot: usize) -> Option<i32> {
        AmmoKind::for_slot(slot).map(|kind| self.ammo[kind as usize])
    }

    /// The policy's `hud` input, in [`HUD_VARIABLES`] order: health and armor per 100 (clamped
    /// to [0, 2]), selected slot per 7, ammo per capacity of its type (clamped to [0, 2]; the
    /// selected weapon's ammo by its own type, 0 for the fist), owned weapons as 0/1, frags per
    /// [`FRAG_SCALE`] (clamped to [-1, 1]).
    pub fn features(&self) -> [f32; HUD_DIM] {
        let ratio = |value: i32, scale: i32| (value as f32 / scale as f32).clamp(0.0, 2.0);
        let slot = usize::try_from(self.selected_weapon).unwrap_or(0);
        let mut out = [0f32; HUD_DIM];
        out[0] = ratio(self.health, FULL_HEALTH);
        out[1] = ratio(self.armor, 100);
        out[2] = (self.selected_weapon as f32 / WEAPON_SLOTS as f32).clamp(0.0, 1.0);
        out[3] = AmmoKind::for_slot(slot).map_or(0.0, |kind| {
            ratio(self.selected_weapon_ammo, kind.capacity())
        });
        for (i, (&count, &capacity)) in self.ammo.iter().zip(&AMMO_CAPACITY).enumerate() {
            out[4 + i] = ratio(count, capacity);
        }
        for (i, &owned) in self.weapons.iter().enumerate() {
            out[8 + i] = if owned > 0 { 1.0 } else { 0.0 };
        }
        out[15] = (self.frags as f32 / FRAG_SCALE).clamp(-1.0, 1.0);
        out
    }
}

/// The policy's `hud` input straight from game variable values in [`HUD_VARIABLES`] order.
pub fn hud_features(values: &[f64]) -> Result<[f32; HUD_DIM]> {
    Ok(Hud::from_values(values)?.features())
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_screen_stack_puts_this_frame_first_and_the_one_before_after_it() {
        let frame = |v: f32| vec![v; SCREEN_LEN];
        let mut one = ScreenStack::new(1);
        assert_eq!(one.push(&frame(0.5)).unwrap(), &frame(0.5)[..]);
        assert_eq!(one.push(&frame(0.25)).unwrap(), &frame(0.25)[..]);
        let mut two = ScreenStack::new(2);
        // The first decision sees its own frame twice.
        assert_eq!(
            two.push(&frame(0.5)).unwrap(),
            &[frame(0.5), frame(0.5)].concat()[..]
        );
        assert_eq!(
            two.push(&frame(0.25)).unwrap(),
            &[frame(0.25), frame(0.5)].concat()[..]
        );
        assert_eq!(
            two.push(&frame(1.0)).unwrap(),
            &[frame(1.0), frame(0.25)].concat()[..]
        );
        assert!(matches!(
            two.push(&[0.0; 3]),
            Err(Error::BufferSize {
                expected: SCREEN_LEN,
                actual: 3,
                ..
            })
        ));
    }

    use super::*;

    #[test]
    fn a_band_is_its_rows_and_one_outside_the_buffer_is_refused() {
        let buffer: Vec<u8> = (0..12).collect();
        assert_eq!(band(&buffer, 3, (1, 2)).unwrap(), &[3, 4, 5, 6, 7, 8]);
        assert_eq!(band(&buffer, 3, (0, 4)).unwrap(), &buffer[..]);
        assert!(matches!(
            band(&buffer, 3, (3, 2)),
            Err(Error::BandOutside {
                top: 3,
                bottom: 5,
                height: 4
            })
        ));
        // The band of a screen resizes as a screen of its rows would.
        let (w, h) = (160, 120);
        let pixels: Vec<u8> = (0..w * h * 3).map(|i| (i / (w * 3)) as u8).collect();
        let mut whole = vec![0f32; SCREEN_LEN];
        let mut middle = vec![0f32; SCREEN_LEN];
        screen_to_input(&pixels, w, h, ScreenFormat::Rgb24, &mut whole).unwrap();
        let rows = band(&pixels, w * 3, (24, 72)).unwrap();
        screen_to_input(rows, w, 72, ScreenFormat::Rgb24, &mut middle).unwrap();
        // Row values are the source row number: the band's first input row is source row
        // 24, the whole screen's first is the mean of rows 0 and 1 (and a bit of 2).
        assert!(
            (middle[0] * 255.0 - 24.0).abs() < 1e-3,
            "{}",
            middle[0] * 255.0
        );
        assert!(whole[0] * 255.0 < 2.0);
        assert!((middle[71 * SCREEN_WIDTH] * 255.0 - 95.0).abs() < 1e-3);
    }

    #[test]
    fn a_mirrored_screen_reverses_every_row_of_every_plane() {
        let screen: Vec<u16> = (0..SCREEN_LEN as u16).collect();
        let mut mirrored = Vec::new();
        extend_mirrored(&mut mirrored, &screen, SCREEN_WIDTH);
        assert_eq!(mirrored.len(), SCREEN_LEN);
        let at = |plane: usize, y: usize, x: usize| (plane * SCREEN_HEIGHT + y) * SCREEN_WIDTH + x;
        for (plane, y, x) in [
            (0, 0, 0),
            (1, 10, 3),
            (2, SCREEN_HEIGHT - 1, SCREEN_WIDTH - 1),
        ] {
            assert_eq!(
                mirrored[at(plane, y, x)],
                screen[at(plane, y, SCREEN_WIDTH - 1 - x)]
            );
        }
        let mut twice = Vec::new();
        extend_mirrored(&mut twice, &mirrored, SCREEN_WIDTH);
        assert_eq!(twice, screen);
    }

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-5
    }

    fn at(out: &[f32], channel: usize, y: usize, x: usize) -> f32 {
        out[channel * PLANE + y * SCREEN_WIDTH + x]
    }

    #[test]
    fn spans_cover_fractional_footprints() {
        // 5 source pixels onto 4: footprints [0,1.25) [1.25,2.5) [2.5,3.75) [3.75,5).
        let s = spans::<4>(5);
        assert_eq!((s[0].first, s[0].last), (0, 1));
        assert!(close(s[0].first_weight, 1.0) && close(s[0].last_weight, 0.25));
        assert_eq!((s[1].first, s[1].last), (1, 2));
        assert!(close(s[1].first_weight, 0.75) && close(s[1].last_weight, 0.5));
        assert_eq!((s[3].first, s[3].last), (3, 4));
        assert!(close(s[3].first_weight, 0.25) && close(s[3].last_weight, 1.0));
        // Upscaling: 2 source pixels onto 4, each output inside one source pixel.
        let up = spans::<4>(2);
        assert_eq!((up[1].first, up[1].last), (0, 0));
        assert_eq!((up[2].first, up[2].last), (1, 1));
        assert!(close(up[2].first_weight, 0.5));
    }

    #[test]
    fn same_size_rgb_is_a_plain_transpose_to_chw() {
        let (w, h) = (SCREEN_WIDTH, SCREEN_HEIGHT);
        let mut pixels = vec![0u8; w * h * 3];
        // Pixel (x=5, y=7) is (255, 51, 0); everything else black.
        let p = (7 * w + 5) * 3;
        pixels[p] = 255;
        pixels[p + 1] = 51;
        let mut out = vec![9.0; SCREEN_LEN];
        screen_to_input(&pixels, w, h, ScreenFormat::Rgb24, &mut out).unwrap();
        assert!(close(at(&out, 0, 7, 5), 1.0));
        assert!(close(at(&out, 1, 7, 5), 0.2));
        assert!(close(at(&out, 2, 7, 5), 0.0));
        assert!(close(at(&out, 0, 7, 6), 0.0));
        assert!(close(out.iter().sum::<f32>(), 1.2));
    }

    #[test]
    fn halving_averages_two_by_two_blocks_and_bgr_swaps_channels() {
        let (w, h) = (SCREEN_WIDTH * 2, SCREEN_HEIGHT * 2);
        let mut pixels = vec![0u8; w * h * 3];
        // The top-left 2x2 block holds blue values 0, 100, 200, 100 (BGR order: byte 0).
        for (i, value) in [(0usize, 0u8), (1, 100), (w, 200), (w + 1, 100)] {
            pixels[i * 3] = value;
        }
        let mut out = vec![0.0; SCREEN_LEN];
        screen_to_input(&pixels, w, h, ScreenFormat::Bgr24, &mut out).unwrap();
        assert!(close(at(&out, 2, 0, 0), 100.0 / 255.0));
        assert!(close(at(&out, 0, 0, 0), 0.0));
        assert!(close(at(&out, 2, 0, 1), 0.0));
    }

    #[test]
    fn engine_sized_gray_frame_keeps_means_and_a_flat_field() {
        let (w, h) = (160, 120);
        let flat = vec![51u8; w * h];
        let mut out = vec![0.0; SCREEN_LEN];
        screen_to_input(&flat, w, h, ScreenFormat::Gray8, &mut out).unwrap();
        assert!(out.iter().all(|&v| close(v, 0.2)));

        // Left half white, right half black: the mean survives the area average and the edge
        // stays sharp, since source column 80 starts output column 64 exactly (80 / 1.25).
        let mut half = vec![0u8; w * h];
        for row in half.chunks_mut(w) {
            row[..80].fill(255);
        }
        screen_to_input(&half, w, h, ScreenFormat::Gray8, &mut out).unwrap();
        let mean = out.iter().sum::<f32>() / SCREEN_LEN as f32;
        assert!(close(mean, 0.5));
        assert!(close(at(&out, 1, 30, 63), 1.0));
        assert!(close(at(&out, 2, 30, 64), 0.0));
    }

    /// The area average written out per output pixel, the definition the fast path keeps.
    fn reference(pixels: &[u8], w: usize, h: usize) -> Vec<f32> {
        let (cols, rows) = (spans::<SCREEN_WIDTH>(w), spans::<SCREEN_HEIGHT>(h));
        let norm = (SCREEN_WIDTH * SCREEN_HEIGHT) as f32 / (w * h) as f32 / 255.0;
        let mut out = vec![0.0; SCREEN_LEN];
        for c in 0..3 {
            for (oy, ys) in rows.iter().enumerate() {
                for (ox, xs) in cols.iter().enumerate() {
                    let mut sum = 0.0;
                    for sy in ys.first..=ys.last {
                        for sx in xs.first..=xs.last {
                            let v = f32::from(pixels[(sy * w + sx) * 3 + c]);
                            sum += ys.weight(sy) * xs.weight(sx) * v;
                        }
                    }
                    out[c * PLANE + oy * SCREEN_WIDTH + ox] = sum * norm;
                }
            }
        }
        out
    }

    #[test]
    fn engine_sized_rgb_matches_the_per_pixel_area_average() {
        for (w, h) in [(160, 120), (320, 240), (200, 125)] {
            let pixels: Vec<u8> = (0..w * h * 3).map(|i| ((i * 7919) % 251) as u8).collect();
            let mut out = vec![0.0; SCREEN_LEN];
            screen_to_input(&pixels, w, h, ScreenFormat::Rgb24, &mut out).unwrap();
            let want = reference(&pixels, w, h);
            let worst = out
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            assert!(worst < 1e-5, "{w}x{h}: worst difference {worst}");
        }
    }

    #[test]
    fn wrong_sizes_and_formats_are_refused() {
        let mut out = vec![0.0; SCREEN_LEN];
        let pixels = vec![0u8; 160 * 120 * 3];
        assert!(matches!(
            screen_to_input(&pixels[1..], 160, 120, ScreenFormat::Rgb24, &mut out),
            Err(Error::BufferSize { .. })
        ));
        assert!(matches!(
            screen_to_input(&pixels, 160, 120, ScreenFormat::Rgb24, &mut out[1..]),
            Err(Error::BufferSize { .. })
        ));
        assert!(matches!(
            screen_to_input(&pixels, 160, 90, ScreenFormat::Rgba32, &mut out),
            Err(Error::UnsupportedFormat(_))
        ));
        assert!(matches!(
            screen_to_input(&[], 0, 120, ScreenFormat::Rgb24, &mut out),
            Err(Error::EmptyScreen { .. })
        ));
        let wide = vec![0u8; 2000 * 2 * 3];
        assert!(matches!(
            screen_to_input(&wide, 2000, 2, ScreenFormat::Rgb24, &mut out),
            Err(Error::ScreenTooWide {
                width: 2000,
                max: 1920
            })
        ));
    }

    fn values() -> Vec<f64> {
        // health 50, armor 150, shotgun (slot 3) with 25 shells, 100 bullets, 25 shells,
        // 0 rockets, 600 cells; fist, pistol and shotgun owned; -3 frags.
        vec![
            50.0, 150.0, 3.0, 25.0, 100.0, 25.0, 0.0, 600.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0,
            -3.0,
        ]
    }

    #[test]
    fn hud_parses_named_fields_and_slot_ammo() {
        let hud = Hud::from_values(&values()).unwrap();
        assert_eq!(hud.health, 50);
        assert_eq!(hud.selected_weapon, 3);
        assert_eq!(hud.ammo, [100, 25, 0, 600]);
        assert!(hud.owns(1) && hud.owns(3) && !hud.owns(4) && !hud.owns(0) && !hud.owns(8));
        assert_eq!(hud.ammo_for_slot(1), None);
        assert_eq!(hud.ammo_for_slot(4), Some(100));
        assert_eq!(hud.ammo_for_slot(5), Some(0));
        assert_eq!(hud.ammo_for_slot(7), Some(600));
        assert_eq!(hud.frags, -3);
        assert!(Hud::from_values(&values()[1..]).is_err());
    }

    #[test]
    fn hud_features_are_normalised_per_variable() {
        let f = hud_features(&values()).unwrap();
        let expected = [
            0.5,
            1.5,
            3.0 / 7.0,
            0.5, // 25 of 50 shells
            0.5,
            0.5,
            0.0,
            2.0, // 600 cells of 300, clamped at 2
            1.0,
            1.0,
            1.0,
            0.0,
            0.0,
            0.0,
            0.0,
            -0.03,
        ];
        for (i, (got, want)) in f.iter().zip(expected).enumerate() {
            assert!(close(*got, want), "feature {i}: {got} != {want}");
        }
        // No weapon in hand and negative health (gibbed) stay in range.
        let mut dead = values();
        dead[0] = -40.0;
        dead[2] = -1.0;
        let f = hud_features(&dead).unwrap();
        assert_eq!((f[0], f[2], f[3]), (0.0, 0.0, 0.0));
    }

    #[test]
    fn a_fine_source_reads_its_screen_from_every_other_pixel_and_its_band_at_full_size() {
        use crate::contract::{FineScreen, ScreenSource};
        // A 320x240 RGB engine screen whose every byte says where it lies.
        let (w, h) = (320usize, 240usize);
        let engine: Vec<u8> = (0..w * h * 3)
            .map(|i| ((i / 3 % w) * 7 + (i / 3 / w) * 13 + i % 3) as u8)
            .collect();
        let source = ScreenSource {
            width: 160,
            height: 120,
            format: "RGB24".into(),
            rows: Some([24, 96]),
            fine: Some(FineScreen {
                scale: 2,
                rows: [38, 82],
            }),
            weapon: true,
        };
        let reader = ScreenReader::new(&source, ScreenFormat::Rgb24);
        assert_eq!(reader.fine_len(), 3 * 88 * 320);
        let (mut screen, mut fine) = (vec![0.0; SCREEN_LEN], vec![0.0; reader.fine_len()]);
        reader.read(&engine, &mut screen, &mut fine).unwrap();
        // The screen is what a 160x120 engine showing every other pixel gives.
        let coarse = subsampled(&engine, w, 3, 2);
        assert_eq!(coarse.len(), 160 * 120 * 3);
        assert_eq!(&coarse[..3], &engine[..3]);
        assert_eq!(&coarse[3..6], &engine[6..9]);
        assert_eq!(
            &coarse[160 * 3..160 * 3 + 3],
            &engine[2 * w * 3..2 * w * 3 + 3]
        );
        let mut want = vec![0.0; SCREEN_LEN];
        let band_bytes = &coarse[24 * 160 * 3..96 * 160 * 3];
        screen_to_input(band_bytes, 160, 72, ScreenFormat::Rgb24, &mut want).unwrap();
        assert_eq!(screen, want);
        // The fine screen is engine rows 76..164, each channel a plane, unresized.
        let plane = 88 * 320;
        for (x, y) in [(0usize, 0usize), (319, 0), (5, 87), (200, 40)] {
            let at = ((76 + y) * w + x) * 3;
            for c in 0..3 {
                assert_eq!(
                    fine[c * plane + y * 320 + x],
                    f32::from(engine[at + c]) / 255.0
                );
            }
        }
        // A plain source wants no fine screen and reads as before.
        let plain = ScreenReader::new(
            &ScreenSource {
                fine: None,
                ..source
            },
            ScreenFormat::Rgb24,
        );
        assert_eq!(plain.fine_len(), 0);
        let mut again = vec![0.0; SCREEN_LEN];
        plain.read(&coarse, &mut again, &mut []).unwrap();
        assert_eq!(again, want);
        assert!(plain.read(&coarse, &mut again, &mut fine).is_err());
    }
}
