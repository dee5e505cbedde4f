//! The hierarchy at play time: the controller picks a worker when the running option
//! ends, the worker acts in the factorized space under rule-based masks computed from
//! the model's own pixel-derived heads and the HUD (no depth, no labels).
use crate::policy::Policy;
use crate::Result;
use d2ah_agent::actions::TURN;
use d2ah_agent::actions::{masked_argmax, masked_sample};
use d2ah_agent::contract::{AuxHead, CardPlay, AUX_COUNT, SCREEN_HEIGHT, SCREEN_WIDTH};
use d2ah_agent::masks::{action_mask, fine_aim_per_tic, MaskInfo, Side, FIELD_OF_VIEW_DEGREES};
use d2ah_agent::obs::{Hud, ScreenStack};
use d2ah_agent::options::{Situation, Termination, Worker};
use d2ah_agent::perception::{
    aim_bearing, aim_column, column_bearing, FrameInfo, ObjectClass, Sighting,
};
use d2ah_agent::rng::SplitMix64;

/// How choices are drawn from the policy's distributions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sampling {
    /// The most likely allowed choice (deterministic).
    Greedy,
    /// A draw from the masked distribution, seeded.
    Stochastic { seed: u64 },
}

/// How the bot aims at an enemy the columns place.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Aim {
    /// At the aim column's centre, with the turn choices' fixed speeds; its slow turn
    /// swings 6 degrees across an enemy near the crosshair.
    #[default]
    Coarse,
    /// Between columns as their scores split ([`aim_bearing`]), and, once near, turning by
    /// what brings the enemy onto the crosshair in one step ([`fine_aim_per_tic`]). It
    /// halves the aim's error (session 17); with [`PlayStyle::fire_after`] 2 it added 0.68
    /// frags a match on the held-out maps (`models/README.md`, session 21).
    Fine,
}

impl Aim {
    /// [`Aim::Fine`] when asked for (a card's `fine_aim`), else [`Aim::Coarse`].
    pub fn fine_if(fine: bool) -> Aim {
        if fine {
            Aim::Fine
        } else {
            Aim::Coarse
        }
    }
}

/// How the bot plays around what the model decides: the play-time options of `play` and
/// of a `demos` student. A model's card gives its aim, fire and run settings
/// ([`PlayStyle::of_card`]); the default is a card's without them (`models/README.md`
/// measures each option, sessions 17, 19 and 21).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlayStyle {
    pub aim: Aim,
    /// Fires only at an enemy the heads saw on this many decisions in a row (1: at once).
    /// What they take for an enemy in a lamp or a wall's pattern mostly lasts a frame: on
    /// the held-out maps 69% of the shipped bot's shots were at no enemy (`demos
    /// --student`'s fire count), and 37% at 2.
    pub fire_after: u32,
    /// Hands the play to the Attacker whenever the heads see an enemy, as the
    /// demonstrator's labeller does, cutting short any other worker's option
    /// ([`handover`]). Without it only the Navigator's option ends on a sighting: the
    /// Collector's ends on a pickup or after `max_steps` (resources are not seen by any
    /// head), so a Collector that meets an enemy fires at it unaimed for up to 7 s. It held
    /// 35% of the decisions on which the shipped bot's heads saw an enemy on the held-out
    /// maps (5-minute traces, seed 1).
    pub attack_on_sight: bool,
    /// Hands the play to the Resources Collector whenever the heads see a pickup and no
    /// enemy, cutting short a Navigator's option, as the labeller does for a needed item
    /// (the heads tell no kind, and some weapon is nearly always missing). Only a model
    /// with resource columns sees pickups.
    pub collect_on_sight: bool,
    /// Always runs (`cl_run`), which the game is started with. A `demos` student walks
    /// whatever its card says: it shares its games with the demonstrator, which walks.
    pub run: bool,
}

impl Default for PlayStyle {
    fn default() -> PlayStyle {
        PlayStyle::of_card(&CardPlay::default())
    }
}

impl PlayStyle {
    /// The play a model card asks for: its aim, fire and movement settings, and no handing
    /// over.
    pub fn of_card(play: &CardPlay) -> PlayStyle {
        PlayStyle {
            aim: Aim::fine_if(play.fine_aim),
            fire_after: play.fire_after,
            attack_on_sight: false,
            collect_on_sight: false,
            run: play.run,
        }
    }
}

/// Play-time options asked for on the command line: each aim, fire or movement setting
/// left unset is the model card's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StyleChoice {
    pub aim: Option<Aim>,
    pub fire_after: Option<u32>,
    pub run: Option<bool>,
    pub attack_on_sight: bool,
    pub collect_on_sight: bool,
}

impl StyleChoice {
    /// `card`'s play with what was asked for put over it.
    pub fn over(self, card: PlayStyle) -> PlayStyle {
        PlayStyle {
            aim: self.aim.unwrap_or(card.aim),
            fire_after: self.fire_after.unwrap_or(card.fire_after),
            attack_on_sight: self.attack_on_sight,
            collect_on_sight: self.collect_on_sight,
            run: self.run.unwrap_or(card.run),
        }
    }
}

/// A model card's play settings ([`CardPlay`]) as command-line options (`play`, `d2ah-train
/// retune`); each one not given is left as the model card has it.
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct CardPlayArgs {
    /// Aim between enemy columns as their scores split, and near the enemy turn onto it in
    /// one decision, instead of at the column's centre with the turn choices' fixed speeds.
    #[arg(long, conflicts_with = "coarse_aim")]
    pub fine_aim: bool,
    /// Aim at the aim column's centre with the turn choices' fixed speeds.
    #[arg(long)]
    pub coarse_aim: bool,
    /// Fire only at an enemy the heads saw on this many decisions in a row (1: at once).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub fire_after: Option<u32>,
    /// Always run: every move and strafe at twice the walking speed (`cl_run`).
    #[arg(long, conflicts_with = "walk")]
    pub run: bool,
    /// Walk, as the demonstrations were recorded.
    #[arg(long)]
    pub walk: bool,
}

/// A pair of opposite flags (clap lets only one be given): `Some(true)` for the first,
/// `Some(false)` for the second, `None` for neither.
fn flag_pair(on: bool, off: bool) -> Option<bool> {
    (on || off).then_some(on)
}

impl CardPlayArgs {
    /// The aim asked for, if any.
    pub fn aim(&self) -> Option<Aim> {
        flag_pair(self.fine_aim, self.coarse_aim).map(Aim::fine_if)
    }

    /// Running or walking, if asked for.
    pub fn run(&self) -> Option<bool> {
        flag_pair(self.run, self.walk)
    }
}

/// What the bot decided this step.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub worker: Worker,
    pub joint: Vec<usize>,
    /// Engine button values for the action space's buttons.
    pub buttons: Vec<f64>,
    /// The aux heads' probabilities, in [`AuxHead`] order.
    pub aux_probabilities: Vec<f32>,
    /// What the bot took the frame to hold (its heads, read with the stall watch and the
    /// held aim): the perception its masks used.
    pub seen: FrameInfo,
    /// How much the view changed since [`STALL_LAG`] decisions ago ([`StallWatch::stalled`]).
    pub view_change: f32,
    /// Whether the heads saw an enemy on this decision itself (not the held aim, and not in
    /// a stall): what counts toward [`PlayStyle::fire_after`] and hands the play over with
    /// [`PlayStyle::attack_on_sight`].
    pub sighted: bool,
}

/// What the pixel-derived heads see in one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct PixelView {
    /// Stands in for privileged perception. Without resource columns no head sees
    /// resources, so one is assumed present and the Collector's option ends on a pickup or
    /// its time limit instead.
    pub frame: FrameInfo,
    /// Where the enemy to aim at is ([`aim_column`]'s centre), from a model with enemy
    /// columns; `None` from one without, or with no column lit.
    pub enemy_bearing: Option<f32>,
    /// Where the pickup nearest the crosshair is (its column's centre), from a model with
    /// resource columns; `None` from one without, or with no column lit.
    pub resource_bearing: Option<f32>,
}

/// Reads the aux heads' logits (flags, then enemy columns if the model has them): an enemy
/// is in view when the enemy-visible flag or an enemy column is above `enemy_threshold`
/// (0: likelier than not, or than none for a column); `aim` says where in its column. A
/// pickup is in view when a resource column (`resource_logits`, from a model that has
/// them) is above its softmax's "none" logit 0.
pub fn pixel_view(
    aux_logits: &[f32],
    resource_logits: Option<&[f32]>,
    enemy_threshold: f32,
    aim: Aim,
) -> PixelView {
    let said = |head: AuxHead| aux_logits[head as usize] > 0.0;
    let columns = &aux_logits[AUX_COUNT..];
    let enemy_bearing = match aim {
        Aim::Fine => aim_bearing(columns, enemy_threshold),
        Aim::Coarse => aim_column(columns, enemy_threshold).map(column_bearing),
    };
    let enemy_flag = aux_logits[AuxHead::EnemyVisible as usize] > enemy_threshold;
    let enemies = match enemy_bearing {
        Some(bearing) => vec![enemy_at(bearing)],
        None if enemy_flag => vec![enemy_at(0.0)],
        None => vec![],
    };
    let resource_bearing =
        resource_logits.and_then(|logits| aim_column(logits, 0.0).map(column_bearing));
    let resources = match (resource_logits, resource_bearing) {
        (None, _) => vec![unseen_sighting(ObjectClass::Ammo, 0.0)],
        (Some(_), Some(bearing)) => vec![unseen_sighting(ObjectClass::Ammo, bearing)],
        (Some(_), None) => vec![],
    };
    PixelView {
        frame: FrameInfo {
            enemies,
            resources,
            obstacle_ahead: said(AuxHead::ObstacleAhead),
            open_way: None,
        },
        enemy_bearing,
        resource_bearing,
    }
}

/// A sighting known only by its bearing (the heads tell no depth, size or identity).
fn unseen_sighting(class: ObjectClass, bearing: f32) -> Sighting {
    Sighting {
        object_id: 0,
        class,
        crosshair_distance: bearing.abs(),
        bearing,
        depth: 0,
        pixels: 0,
    }
}

fn enemy_at(bearing: f32) -> Sighting {
    unseen_sighting(ObjectClass::Enemy, bearing)
}

fn sigmoid(logit: f32) -> f32 {
    1.0 / (1.0 + (-logit).exp())
}

/// Play-time controller + workers over a loaded policy.
pub struct Brain {
    policy: Policy,
    termination: Termination,
    sampling: Sampling,
    rng: SplitMix64,
    /// Whether the rule-based masks apply: asked for by the caller and by the model card.
    masks: bool,
    space: d2ah_agent::actions::ActionSpace,
    option: Option<(Worker, u32)>,
    last: Option<(FrameInfo, Hud)>,
    /// The way the running worker began turning off the obstacle ahead (rule 1).
    turning_away: Option<Side>,
    track: AimTrack,
    /// Degrees its own buttons turned on the last decision, which the aim's held bearing
    /// was moved by.
    own_turn: f64,
    stall: StallWatch,
    /// Tics per decision, to know how far a turn choice turns.
    frame_skip: u32,
    /// See [`pixel_view`]; the model card's unless set.
    enemy_threshold: f32,
    style: PlayStyle,
    /// Decisions in a row on which the heads saw an enemy (the held aim keeps the count).
    sightings: u32,
    /// The frames the model sees at once, its card's `screen_frames`.
    frames: ScreenStack,
}

/// The count of sightings in a row after a decision that `detected` an enemy or not, while
/// the held aim is `holding` one: a hold neither adds to it nor ends it.
fn count_sightings(before: u32, detected: bool, holding: bool) -> u32 {
    match (detected, holding) {
        (true, _) => before.saturating_add(1),
        (false, true) => before,
        (false, false) => 0,
    }
}

/// Who runs the next decision's option.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Handover {
    /// The running option goes on.
    Keep,
    /// The controller picks a worker (the running option ended, or none runs).
    ToController,
    /// The Attacker takes over at once, whatever the controller would pick.
    ToAttacker,
    /// The Resources Collector takes over at once.
    ToCollector,
}

/// The handover after a decision on which the `running` worker's option `ended` or not,
/// with the heads having `sighted` an enemy (and attack on sight asked for,
/// [`PlayStyle::attack_on_sight`]) or else a `pickup` (and collect on sight asked for,
/// [`PlayStyle::collect_on_sight`]). A sighted enemy hands any other worker's option to
/// the Attacker, ended or not; a running Attacker keeps its option. A pickup hands an
/// ended option, or a Navigator's, to the Collector.
pub fn handover(running: Option<Worker>, ended: bool, sighted: bool, pickup: bool) -> Handover {
    match running {
        Some(Worker::Attacker) if sighted && !ended => Handover::Keep,
        _ if sighted => Handover::ToAttacker,
        None | Some(Worker::EnemiesNavigator) if pickup => Handover::ToCollector,
        Some(_) if pickup && ended => Handover::ToCollector,
        Some(_) if !ended => Handover::Keep,
        _ => Handover::ToController,
    }
}

/// Decisions between the two views the stall watch compares: about a second of play, in
/// which walking or turning takes the bot far from where it was, while a bot pressed into a
/// corner, or rocking left and right in one, sees the same view again.
pub const STALL_LAG: usize = 10;
/// Decisions a stall is held once seen, as an obstacle ahead: long enough for the turn away
/// to face another way (rule 1), not only to nudge the view out of the watch's match.
pub const STALL_HOLD: u32 = 6;
/// Below this dissimilarity (one less the normalized correlation of the two views'
/// brightness, at their best match) the view counts as unchanged. Correlation, not plain
/// difference, because flickering sector lights change every pixel's brightness while the
/// picture stays the same. Measured on the test maps (three 5-minute games, positions from
/// a diagnostic build): under 0.15 for every lag in which a bot pressed into a corner
/// stayed put, and for 4 of 561 lags in which it moved 120 map units.
pub const STILL_VIEW: f32 = 0.15;
/// The watch compares views at half the policy screen's resolution: a quarter of the work,
/// and the pooling smooths the half-pixel sway of a view pressed against a wall.
const VIEW_WIDTH: usize = SCREEN_WIDTH / 2;
const VIEW_HEIGHT: usize = SCREEN_HEIGHT / 2;
/// Rows and columns of the half-resolution view compared: the view above the weapon (its
/// sprite sways while the player pushes against a wall), inside a margin for shifts.
const VIEW_ROWS: std::ops::Range<usize> = 2..20;
const VIEW_COLUMNS: std::ops::Range<usize> = 3..VIEW_WIDTH - 3;
/// Rows and columns (of the half-resolution view) the whole view may move between the two
/// views without counting as a change: the view bobs while the player walks, against a
/// wall too.
const BOB_ROWS: isize = 2;
const BOB_COLUMNS: isize = 2;

/// Watches the policy screen for a view that comes back after [`STALL_LAG`] decisions.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StallWatch {
    /// The last views' pooled brightness ([`brightness`]), oldest first, at most
    /// `STALL_LAG + 1`.
    views: std::collections::VecDeque<Vec<f32>>,
    /// Decisions left of the stall being held.
    hold: u32,
}

impl StallWatch {
    /// Takes this decision's screen (CHW, `SCREEN_LEN` values): true while the view is
    /// the one of [`STALL_LAG`] decisions ago, and for [`STALL_HOLD`] decisions after.
    /// Also returns the dissimilarity measured (infinite until the watch has a view that
    /// old), for the trace.
    pub fn stalled(&mut self, screen: &[f32]) -> (bool, f32) {
        if self.views.len() > STALL_LAG {
            self.views.pop_front();
        }
        self.views.push_back(brightness(screen));
        let change = match (self.views.front(), self.views.back()) {
            (Some(before), Some(now)) if self.views.len() > STALL_LAG => view_change(before, now),
            _ => f32::INFINITY,
        };
        if change < STILL_VIEW {
            self.hold = STALL_HOLD;
        }
        let stalled = self.hold > 0;
        self.hold = self.hold.saturating_sub(1);
        (stalled, change)
    }
}

/// The brightness of a CHW screen (the mean of its colour planes) pooled over 2x2 pixels:
/// [`VIEW_HEIGHT`] rows of [`VIEW_WIDTH`].
fn brightness(screen: &[f32]) -> Vec<f32> {
    let plane = SCREEN_HEIGHT * SCREEN_WIDTH;
    let pixel = |y: usize, x: usize| {
        let i = y * SCREEN_WIDTH + x;
        screen[i] + screen[plane + i] + screen[2 * plane + i]
    };
    let mut view = Vec::with_capacity(VIEW_HEIGHT * VIEW_WIDTH);
    for y in 0..VIEW_HEIGHT {
        for x in 0..VIEW_WIDTH {
            let (top, left) = (2 * y, 2 * x);
            let sum = pixel(top, left)
                + pixel(top, left + 1)
                + pixel(top + 1, left)
                + pixel(top + 1, left + 1);
            view.push(sum / 12.0);
        }
    }
    view
}

/// One less the normalized correlation of `after`'s view with `before`'s, at the shift of
/// up to [`BOB_ROWS`] and [`BOB_COLUMNS`] that matches them best: 0 for the same picture
/// (under any brightness), about 1 for unrelated ones. Two flat views (nothing to
/// correlate) count as the same when their brightness is.
fn view_change(before: &[f32], after: &[f32]) -> f32 {
    let mut best = f32::INFINITY;
    for dy in -BOB_ROWS..=BOB_ROWS {
        for dx in -BOB_COLUMNS..=BOB_COLUMNS {
            let (mut sa, mut sb, mut saa, mut sbb, mut sab) = (0f64, 0f64, 0f64, 0f64, 0f64);
            for y in VIEW_ROWS {
                let row_after = &after[y * VIEW_WIDTH..][VIEW_COLUMNS];
                let start = y.saturating_add_signed(dy) * VIEW_WIDTH;
                let columns = VIEW_COLUMNS.start.saturating_add_signed(dx)..;
                let row_before = &before[start..][columns];
                for (&a, &b) in row_after.iter().zip(row_before) {
                    let (a, b) = (f64::from(a), f64::from(b));
                    sa += a;
                    sb += b;
                    saa += a * a;
                    sbb += b * b;
                    sab += a * b;
                }
            }
            let n = (VIEW_ROWS.len() * VIEW_COLUMNS.len()) as f64;
            let var_a = saa - sa * sa / n;
            let var_b = sbb - sb * sb / n;
            let covariance = sab - sa * sb / n;
            // A variance of 1e-4 per pixel is a flat wall, below any texture's.
            let flat = 1e-4 * n;
            let change = if var_a < flat && var_b < flat {
                ((sa - sb) / n).abs() as f32 * 10.0
            } else {
                (1.0 - covariance / (var_a * var_b).sqrt().max(f64::MIN_POSITIVE)) as f32
            };
            best = best.min(change);
        }
    }
    best
}

/// The obstacle head's probability above which a wall may be within a rocket's blast. The
/// head is trained for a wall one step (30 map units) ahead, none for the blast's 128;
/// a doubtful reading of it stands in for the wider distance.
pub const BLAST_NEAR_OBSTACLE: f32 = 0.2;

/// Steps the aim holds on an enemy the columns stop seeing: a detection that flickers off
/// for a frame or two should not drop the target.
pub const HOLD_AIM_STEPS: u32 = 2;

/// The enemy last seen by the columns: its bearing, moved by each turn since, and the steps
/// it has gone unseen.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AimTrack(Option<(f32, u32)>);

impl AimTrack {
    /// The bearing to aim at now: this frame's detection, or else the last one for
    /// [`HOLD_AIM_STEPS`] steps.
    pub fn update(&mut self, seen: Option<f32>) -> Option<f32> {
        self.0 = match seen {
            Some(bearing) => Some((bearing, 0)),
            None => self
                .0
                .filter(|&(_, unseen)| unseen < HOLD_AIM_STEPS)
                .map(|(bearing, unseen)| (bearing, unseen + 1)),
        };
        self.0.map(|(bearing, _)| bearing)
    }

    /// Moves the held bearing by a turn of `degrees` (positive: right, which moves what is
    /// ahead to the left).
    pub fn turned(&mut self, degrees: f32) {
        if let Some((bearing, _)) = &mut self.0 {
            *bearing -= degrees / FIELD_OF_VIEW_DEGREES;
        }
    }
}

impl Brain {
    pub fn new(policy: Policy, sampling: Sampling, masks: bool) -> Brain {
        let seed = match sampling {
            Sampling::Greedy => 0,
            Sampling::Stochastic { seed } => seed,
        };
        let masks = masks && policy.card().action_masks;
        let frame_skip = policy.card().inputs.frame_skip;
        let enemy_threshold = policy.card().enemy_threshold;
        let style = PlayStyle::of_card(&policy.card().play);
        let space = policy.card().action_space.clone();
        let frames = ScreenStack::new(policy.card().inputs.screen_frames);
        Brain {
            policy,
            termination: Termination::default(),
            sampling,
            rng: SplitMix64::new(seed),
            masks,
            space,
            option: None,
            last: None,
            turning_away: None,
            track: AimTrack::default(),
            own_turn: 0.0,
            stall: StallWatch::default(),
            frame_skip,
            enemy_threshold,
            style,
            sightings: 0,
            frames,
        }
    }

    /// How it plays now: its card's [`PlayStyle`] unless set.
    pub fn style(&self) -> PlayStyle {
        self.style
    }

    /// Plays in `style` instead of its card's [`PlayStyle`].
    pub fn set_style(&mut self, style: PlayStyle) {
        self.style = style;
    }

    /// Plays at `tics` per decision instead of the model card's frame skip.
    pub fn set_frame_skip(&mut self, tics: u32) {
        self.frame_skip = tics;
    }

    /// Takes enemy columns above `logit` for enemies instead of the model card's threshold.
    pub fn set_enemy_threshold(&mut self, logit: f32) {
        self.enemy_threshold = logit;
    }

    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    fn pick(&mut self, logits: &[f32], allowed: &[bool]) -> usize {
        match self.sampling {
            Sampling::Greedy => masked_argmax(logits, allowed),
            Sampling::Stochastic { .. } => {
                let u = self.rng.unit();
                masked_sample(logits, allowed, u)
            }
        }
    }

    /// Decides one step from the policy input (`screen` in [0, 1], the fine screen of a
    /// model with one, else empty, HUD features) and the parsed HUD.
    pub fn decide(
        &mut self,
        screen: &[f32],
        fine: &[f32],
        hud_features: &[f32],
        hud: Hud,
    ) -> Result<Decision> {
        self.decide_seeing(screen, fine, hud_features, hud, |view| view)
    }

    /// [`Brain::decide`], with what the heads saw passed through `sees` before the
    /// play-time rules act on it: how the trainer's probes give the policy other eyes
    /// (`demos --student-eyes`). The bot itself only ever calls [`Brain::decide`].
    pub fn decide_seeing(
        &mut self,
        screen: &[f32],
        fine: &[f32],
        hud_features: &[f32],
        hud: Hud,
        sees: impl FnOnce(PixelView) -> PixelView,
    ) -> Result<Decision> {
        let out = self
            .policy
            .run(self.frames.push(screen)?, fine, hud_features)?;
        let aux_probabilities: Vec<f32> = out.aux_logits.iter().map(|&l| sigmoid(l)).collect();
        let PixelView {
            mut frame,
            enemy_bearing,
            resource_bearing,
        } = sees(pixel_view(
            &out.aux_logits,
            out.resource_logits.as_deref(),
            self.enemy_threshold,
            self.style.aim,
        ));
        // A view that came back is an obstacle ahead, whatever the heads say, and
        // holds no live enemy: what they take for one there is a lamp or a pattern on the
        // wall (a real one moves, or shoots back), and aiming at it would hold the bot still.
        let (stalled, view_change) = self.stall.stalled(screen);
        if stalled {
            frame.obstacle_ahead = true;
            frame.enemies.clear();
            self.track = AimTrack::default();
        }
        let seen = enemy_bearing.filter(|_| !stalled);
        let detected = frame.enemy_visible();
        let enemy_bearing = self.track.update(seen);
        self.sightings = count_sightings(self.sightings, detected, enemy_bearing.is_some());
        if let (None, Some(held)) = (seen, enemy_bearing) {
            frame.enemies = vec![enemy_at(held)];
        }
        let ends = match (&self.option, &self.last) {
            (Some((worker, steps)), Some((last_frame, last_hud))) => self.termination.option_ends(
                *worker,
                *steps,
                Situation {
                    frame: last_frame,
                    hud: last_hud,
                },
                Situation {
                    frame: &frame,
                    hud: &hud,
                },
            ),
            _ => true,
        };
        let running = self.option.map(|(worker, _)| worker);
        let pickup = self.style.collect_on_sight && resource_bearing.is_some() && !detected;
        let handover = handover(
            running,
            ends,
            self.style.attack_on_sight && detected,
            pickup,
        );
        let worker = match handover {
            Handover::Keep => None,
            Handover::ToAttacker => Some(Worker::Attacker),
            Handover::ToCollector => Some(Worker::ResourcesCollector),
            Handover::ToController if !self.policy.card().controller => Some(Worker::Attacker),
            Handover::ToController => {
                let all = [true; d2ah_agent::contract::WORKER_COUNT];
                let index = self.pick(&out.option_logits, &all);
                Some(Worker::from_index(index).expect("option index within the worker count"))
            }
        };
        let new_option = worker.is_some();
        if let Some(worker) = worker {
            self.option = Some((worker, 0));
        }
        let (worker, steps) = self.option.expect("an option is running");
        self.option = Some((worker, steps + 1));

        let total = self.space.total();
        let logits = &out.action_logits[worker.index() * total..(worker.index() + 1) * total];
        let info = MaskInfo {
            enemy_visible: frame.enemy_visible() && self.sightings >= self.style.fire_after,
            obstacle_ahead: frame.obstacle_ahead,
            blast_near: frame.obstacle_ahead
                || aux_probabilities[AuxHead::ObstacleAhead as usize] > BLAST_NEAR_OBSTACLE,
            hud,
            usable_item: None,
            turning_away: self
                .turning_away
                .filter(|_| frame.obstacle_ahead && !new_option),
            enemy_bearing,
            resource_bearing,
        };
        let allowed = if self.masks {
            action_mask(&self.space, worker, &info)
        } else {
            vec![true; total]
        };
        let ranges: Vec<(usize, usize)> = self
            .space
            .sub_spaces
            .iter()
            .zip(self.space.offsets())
            .map(|(sub, start)| (start, start + sub.choices.len()))
            .collect();
        let joint: Vec<usize> = ranges
            .iter()
            .map(|&(start, end)| self.pick(&logits[start..end], &allowed[start..end]))
            .collect();
        self.turning_away = self.turn_side(&joint).filter(|_| frame.obstacle_ahead);
        let mut buttons = self.space.decode(&joint)?;
        // Rule 5 has already chosen the turn's way; near the enemy its speed is the aim's.
        let fine_turn = enemy_bearing
            .filter(|_| self.masks && self.style.aim == Aim::Fine && worker == Worker::Attacker)
            .and_then(|bearing| fine_aim_per_tic(bearing * FIELD_OF_VIEW_DEGREES, self.frame_skip));
        if let Some(per_tic) = fine_turn {
            self.space.set_turn(&mut buttons, per_tic);
        }
        // Turning right by d degrees moves what is ahead d degrees to the left.
        let turned = self.degrees_turned(&buttons);
        self.track.turned(turned as f32);
        self.own_turn = turned;
        self.last = Some((frame.clone(), hud));
        Ok(Decision {
            worker,
            joint,
            buttons,
            aux_probabilities,
            seen: frame,
            view_change,
            sighted: detected,
        })
    }

    /// The side `joint` turns to, if it turns.
    fn turn_side(&self, joint: &[usize]) -> Option<Side> {
        let at = self.space.sub_spaces.iter().position(|s| s.name == TURN)?;
        Side::of_turn(&self.space.sub_spaces[at].choices[joint[at]].name)
    }

    /// Degrees `buttons` turn over one decision's tics (positive: right).
    fn degrees_turned(&self, buttons: &[f64]) -> f64 {
        self.space.turn_degrees(buttons) * f64::from(self.frame_skip)
    }

    /// Tells it that `buttons` were played instead of its last decision's (a demonstrator
    /// drove): the aim's held bearing follows the turn that was made, not its own.
    pub fn drove_instead(&mut self, buttons: &[f64]) {
        let turned = self.degrees_turned(buttons);
        self.track.turned((turned - self.own_turn) as f32);
        self.own_turn = turned;
    }

    /// Forgets the running option (after a death or a new episode).
    pub fn reset(&mut self) {
        self.option = None;
        self.last = None;
        self.turning_away = None;
        self.track = AimTrack::default();
        self.stall = StallWatch::default();
        self.sightings = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use d2ah_agent::contract::{ENEMY_COLUMNS, RESOURCE_COLUMNS};

    /// A CHW screen of a textured wall, `across` pixels to the side and `up` rows up, lit
    /// at `light`, with the weapon sprite's rows filled with `weapon`.
    fn wall_view(across: usize, up: usize, light: f32, weapon: f32) -> Vec<f32> {
        let texel = |x: usize, y: usize| {
            // SplitMix64's finalizer: no correlation between neighbouring texels.
            let mut z = ((x as u64) << 16) | y as u64;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) % 100) as f32 / 100.0
        };
        let mut screen = Vec::with_capacity(3 * SCREEN_HEIGHT * SCREEN_WIDTH);
        for _channel in 0..3 {
            for y in 0..SCREEN_HEIGHT {
                for x in 0..SCREEN_WIDTH {
                    let value = if y >= 44 {
                        weapon
                    } else {
                        light * texel(x + across, y + up)
                    };
                    screen.push(value);
                }
            }
        }
        screen
    }

    #[test]
    fn a_view_that_comes_back_a_second_later_is_a_stall_held_for_the_turn_away() {
        let mut watch = StallWatch::default();
        for k in 0..3 * STALL_LAG {
            let (stalled, change) = watch.stalled(&wall_view(14 * k, 0, 1.0, 0.0));
            assert!(!stalled, "walking past at step {k}: {change}");
            assert_eq!(
                change.is_finite(),
                k >= STALL_LAG,
                "a view {STALL_LAG} old at {k}"
            );
        }
        // Pressed against the wall: the view bobs up and down and sways a little, the weapon
        // swings and the sector light flickers, and none of that is a change of view.
        let pressed: Vec<bool> = (0..STALL_LAG + 2)
            .map(|i| {
                let (across, up) = (1000 + 2 * (i % 3), 2 * (i % 3));
                let light = [1.0, 0.7, 0.85][i % 3];
                watch
                    .stalled(&wall_view(across, up, light, (i % 2) as f32))
                    .0
            })
            .collect();
        let mut expected = vec![false; STALL_LAG];
        expected.extend([true, true]);
        assert_eq!(pressed, expected);
        // Turning away: the stall holds for the turn, then ends.
        let turning: Vec<bool> = (0..STALL_HOLD + 1)
            .map(|i| {
                watch
                    .stalled(&wall_view(2000 + 40 * i as usize, 0, 1.0, 0.0))
                    .0
            })
            .collect();
        let mut expected = vec![true; STALL_HOLD as usize - 1];
        expected.extend([false, false]);
        assert_eq!(turning, expected);
    }

    #[test]
    fn views_differ_by_their_picture_not_by_small_shifts_or_light() {
        let change = |a: &[f32], b: &[f32]| view_change(&brightness(a), &brightness(b));
        let view = wall_view(0, 0, 1.0, 0.0);
        let same = change(&view, &view);
        assert!(same.abs() < 1e-4, "{same}");
        // Shifts up to the bob allowance (in screen pixels, twice the pooled view's).
        let most = 2 * BOB_COLUMNS as usize;
        let bobbed = change(&view, &wall_view(most, 2 * BOB_ROWS as usize, 0.6, 1.0));
        assert!(bobbed < 1e-3, "{bobbed}");
        let elsewhere = change(&view, &wall_view(most + 4, 0, 1.0, 0.0));
        assert!(elsewhere > 0.5, "{elsewhere}");
        // Flat walls: alike when equally lit, not when one is much darker.
        let flat = |v: f32| vec![v; 3 * SCREEN_HEIGHT * SCREEN_WIDTH];
        assert!(change(&flat(0.3), &flat(0.305)) < STILL_VIEW);
        assert!(change(&flat(0.3), &flat(0.6)) > STILL_VIEW);
    }

    #[test]
    fn the_aim_holds_a_lost_enemy_for_a_few_steps_and_follows_the_turns() {
        let mut track = AimTrack::default();
        assert_eq!(track.update(None), None);
        assert_eq!(track.update(Some(0.2)), Some(0.2));
        // Turning 9 degrees right moves it a tenth of the view to the left.
        track.turned(9.0);
        let held = track.update(None).unwrap();
        assert!((held - 0.1).abs() < 1e-6);
        for _ in 1..HOLD_AIM_STEPS {
            assert!(track.update(None).is_some());
        }
        assert_eq!(
            track.update(None),
            None,
            "held {HOLD_AIM_STEPS} steps, then dropped"
        );
        track.turned(9.0);
        assert_eq!(track.update(None), None);
    }

    #[test]
    fn a_cards_aim_and_fire_settings_hold_unless_the_command_line_says_otherwise() {
        let card = PlayStyle::of_card(&CardPlay {
            fine_aim: true,
            fire_after: 2,
            run: true,
        });
        assert_eq!((card.aim, card.fire_after, card.run), (Aim::Fine, 2, true));
        assert!(!card.attack_on_sight && !card.collect_on_sight);
        // A card without them plays as every bot before them did.
        assert_eq!(
            PlayStyle::of_card(&CardPlay::default()),
            PlayStyle::default()
        );
        assert_eq!(
            (
                PlayStyle::default().aim,
                PlayStyle::default().fire_after,
                PlayStyle::default().run
            ),
            (Aim::Coarse, 1, false)
        );
        assert_eq!(StyleChoice::default().over(card), card);
        let asked = StyleChoice {
            aim: Some(Aim::Coarse),
            fire_after: None,
            run: Some(false),
            attack_on_sight: true,
            collect_on_sight: false,
        };
        let played = asked.over(card);
        assert_eq!(
            (played.aim, played.fire_after, played.run),
            (Aim::Coarse, 2, false)
        );
        assert!(played.attack_on_sight);
    }

    #[test]
    fn sightings_count_fresh_detections_in_a_row_through_the_held_aim() {
        let run = |steps: &[(bool, bool)]| {
            steps.iter().fold(0, |count, &(detected, holding)| {
                count_sightings(count, detected, holding)
            })
        };
        // A phantom of one frame, then held: one sighting, not enough to fire after 2.
        assert_eq!(run(&[(true, true), (false, true), (false, true)]), 1);
        // Seen twice: enough, and still through a flicker the aim holds.
        assert_eq!(run(&[(true, true), (true, true)]), 2);
        assert_eq!(run(&[(true, true), (true, true), (false, true)]), 2);
        // Gone from the heads and the hold: start again.
        assert_eq!(run(&[(true, true), (true, true), (false, false)]), 0);
        assert_eq!(count_sightings(u32::MAX, true, true), u32::MAX);
    }

    #[test]
    fn a_sighting_hands_any_other_option_to_the_attacker() {
        use Handover::*;
        for worker in Worker::ALL {
            assert_eq!(
                handover(Some(worker), false, false, false),
                Keep,
                "{worker:?}"
            );
            assert_eq!(
                handover(Some(worker), true, false, false),
                ToController,
                "{worker:?}"
            );
            for pickup in [false, true] {
                assert_eq!(
                    handover(Some(worker), true, true, pickup),
                    ToAttacker,
                    "{worker:?}"
                );
                let cut_short = if worker == Worker::Attacker {
                    Keep
                } else {
                    ToAttacker
                };
                assert_eq!(
                    handover(Some(worker), false, true, pickup),
                    cut_short,
                    "{worker:?}"
                );
            }
        }
        assert_eq!(handover(None, true, false, false), ToController);
        assert_eq!(handover(None, true, true, false), ToAttacker);
    }

    #[test]
    fn a_pickup_in_view_hands_an_ended_or_navigating_option_to_the_collector() {
        use Handover::*;
        for worker in Worker::ALL {
            assert_eq!(
                handover(Some(worker), true, false, true),
                ToCollector,
                "{worker:?}"
            );
            let cut_short = if worker == Worker::EnemiesNavigator {
                ToCollector
            } else {
                Keep
            };
            assert_eq!(
                handover(Some(worker), false, false, true),
                cut_short,
                "{worker:?}"
            );
        }
        assert_eq!(handover(None, true, false, true), ToCollector);
    }

    #[test]
    fn pixel_view_reads_flags_and_aims_at_the_lit_column_nearest_the_crosshair() {
        // Flags alone (a model from before the enemy columns): no bearing to aim by.
        let old = pixel_view(&[2.0, -1.0], None, 0.0, Aim::Fine);
        assert!(old.frame.enemy_visible());
        assert!(!old.frame.obstacle_ahead);
        assert_eq!(old.enemy_bearing, None);

        let mut logits = vec![-4.0; AUX_COUNT + ENEMY_COLUMNS];
        logits[AuxHead::ObstacleAhead as usize] = 1.0;
        let none = pixel_view(&logits, None, 0.0, Aim::Coarse);
        assert!(!none.frame.enemy_visible() && none.frame.obstacle_ahead);
        assert_eq!(none.enemy_bearing, None);

        // Columns 1 and 8 above "none": the likelier, 1, is aimed at. A lit column counts as
        // an enemy in view even when the flag says no.
        logits[AUX_COUNT + 1] = 3.0;
        logits[AUX_COUNT + 8] = 0.2;
        let view = pixel_view(&logits, None, 0.0, Aim::Coarse);
        assert_eq!(view.enemy_bearing, Some(column_bearing(1)));
        assert!(view.frame.enemy_visible());
        assert_eq!(
            view.frame.target_enemy().unwrap().bearing,
            column_bearing(1)
        );
        // The fine aim reads between columns: 5 and 6 as sure put the enemy on the
        // crosshair, where the coarse one takes the nearer centre, 3.75 degrees off.
        logits[AUX_COUNT + 1] = -4.0;
        logits[AUX_COUNT + 5] = 2.0;
        logits[AUX_COUNT + 6] = 2.0;
        let fine = pixel_view(&logits, None, 0.0, Aim::Fine)
            .enemy_bearing
            .unwrap();
        assert!(fine.abs() < 1e-3, "{fine}");
        let coarse = pixel_view(&logits, None, 0.0, Aim::Coarse)
            .enemy_bearing
            .unwrap();
        assert_eq!(coarse.abs(), column_bearing(6));
    }

    #[test]
    fn resource_columns_place_the_pickup_or_see_none() {
        let aux = vec![-4.0; AUX_COUNT + ENEMY_COLUMNS];
        // Without resource columns one pickup is assumed, somewhere ahead.
        let old = pixel_view(&aux, None, 0.0, Aim::Coarse);
        assert_eq!(old.frame.resources.len(), 1);
        assert_eq!(old.resource_bearing, None);
        let mut resources = vec![-2.0; RESOURCE_COLUMNS];
        let none = pixel_view(&aux, Some(&resources), 0.0, Aim::Coarse);
        assert!(none.frame.resources.is_empty() && none.resource_bearing.is_none());
        resources[10] = 1.0;
        let seen = pixel_view(&aux, Some(&resources), 0.0, Aim::Coarse);
        assert_eq!(seen.resource_bearing, Some(column_bearing(10)));
        assert_eq!(seen.frame.resources[0].bearing, column_bearing(10));
        assert!(!seen.frame.enemy_visible());
    }

    #[test]
    fn a_lower_enemy_threshold_sees_the_doubtful_enemies_too() {
        let mut logits = vec![-4.0; AUX_COUNT + ENEMY_COLUMNS];
        logits[AUX_COUNT + 3] = -1.0;
        assert!(!pixel_view(&logits, None, 0.0, Aim::Coarse)
            .frame
            .enemy_visible());
        let view = pixel_view(&logits, None, -1.5, Aim::Coarse);
        assert_eq!(view.enemy_bearing, Some(column_bearing(3)));
        // Of two doubtful columns the likelier is aimed at, as above the default.
        logits[AUX_COUNT + 9] = -0.5;
        assert_eq!(
            pixel_view(&logits, None, -1.5, Aim::Coarse).enemy_bearing,
            Some(column_bearing(9))
        );
        // The flag alone, below 0 but above the threshold, is an enemy ahead.
        let flags = [-1.0, -3.0];
        assert!(!pixel_view(&flags, None, 0.0, Aim::Coarse)
            .frame
            .enemy_visible());
        assert!(pixel_view(&flags, None, -1.5, Aim::Coarse)
            .frame
            .enemy_visible());
        // A higher threshold ignores what is only slightly likelier than not.
        logits[AUX_COUNT + 9] = 0.5;
        assert!(!pixel_view(&logits, None, 1.0, Aim::Coarse)
            .frame
            .enemy_visible());
    }
}
