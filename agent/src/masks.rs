//! Rule-based action masks (paper IV-D): plain FPS sense that rules choices out before the
//! worker samples. Rules match sub-spaces and choices by name (see [`crate::actions`]), so
//! they apply to any action space; sub-spaces a space lacks are simply not constrained.

use crate::actions::{
    choice_slot, ActionSpace, ACTIVATE_ITEM, ATTACK, DROP_ITEM, DROP_WEAPON, FIRE, FORWARD, MOVE,
    TOOL, TURN, WEAPON,
};
use crate::obs::{Hud, FULL_HEALTH};
use crate::options::Worker;
use crate::perception::FrameInfo;

/// Degrees of the horizontal field of view a bearing is measured in (ViZDoom's default 90).
pub const FIELD_OF_VIEW_DEGREES: f32 = 90.0;
/// Off by more than this, turn fast (30 degrees a step at frame skip 4).
pub const FAST_TURN_ABOVE_DEGREES: f32 = 18.0;
/// Off by more than this, turn slowly (6 degrees a step).
pub const SLOW_TURN_ABOVE_DEGREES: f32 = 3.0;
/// Fire when the target is this close to the crosshair.
pub const FIRE_WITHIN_DEGREES: f32 = 5.0;

/// What the rules look at. In training it comes from privileged perception; at play time
/// from the model's auxiliary heads and the HUD.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MaskInfo {
    pub enemy_visible: bool,
    pub obstacle_ahead: bool,
    /// Whether what a shot would hit ahead may be within a rocket's blast of the shooter:
    /// the enemy aimed at, or a wall. Wider than [`MaskInfo::obstacle_ahead`], which means
    /// one step away.
    pub blast_near: bool,
    pub hud: Hud,
    /// Whether the selected inventory item can be activated; `None` when unknown (the game
    /// variables do not tell), which leaves it to the other rules.
    pub usable_item: Option<bool>,
    /// The way this worker began turning off the obstacle it still faces, if it did.
    pub turning_away: Option<Side>,
    /// Bearing of the enemy nearest the crosshair ([`crate::perception::Sighting::bearing`]),
    /// when the source tells where it is; `None` leaves aiming to the policy.
    pub enemy_bearing: Option<f32>,
    /// Bearing of the pickup the Resources Collector goes for, when the source tells where
    /// it is; `None` leaves its way to the policy.
    pub resource_bearing: Option<f32>,
}

/// A turning direction, read from a turn choice's name (`left_fast`, `right_slow`...).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    Left,
    Right,
}

impl Side {
    /// The side a choice of the turn sub-space turns to, if it turns.
    pub fn of_turn(choice: &str) -> Option<Side> {
        if choice.starts_with("left") {
            Some(Side::Left)
        } else if choice.starts_with("right") {
            Some(Side::Right)
        } else {
            None
        }
    }
}

impl MaskInfo {
    /// The mask inputs from training-time perception.
    pub fn privileged(frame: &FrameInfo, hud: Hud) -> MaskInfo {
        MaskInfo {
            enemy_visible: frame.enemy_visible(),
            obstacle_ahead: frame.obstacle_ahead,
            blast_near: frame.obstacle_ahead
                || frame.target_enemy().is_some_and(|s| s.depth < BLAST_DEPTH),
            hud,
            usable_item: None,
            turning_away: None,
            enemy_bearing: frame.target_enemy().map(|s| s.bearing),
            resource_bearing: crate::scripted::collector_target(frame, &hud).map(|s| s.bearing),
        }
    }
}

/// The turn that brings a target `degrees` off the crosshair (negative: to the left) closer:
/// fast when far off, slow when near, none once within [`SLOW_TURN_ABOVE_DEGREES`].
pub fn turn_toward(degrees: f32) -> Option<&'static str> {
    let left = degrees < 0.0;
    let size = degrees.abs();
    if size > FAST_TURN_ABOVE_DEGREES {
        Some(if left { "left_fast" } else { "right_fast" })
    } else if size > SLOW_TURN_ABOVE_DEGREES {
        Some(if left { "left_slow" } else { "right_slow" })
    } else {
        None
    }
}

/// The turn, in degrees per tic, that brings a target `degrees` off the crosshair onto it
/// in one step of `frame_skip` tics, where [`turn_toward`] turns slowly or not at all
/// (within [`FAST_TURN_ABOVE_DEGREES`]). The slow turn's fixed 6 degrees a step overshoots
/// a target 4 degrees off by 2 and leaves one 2.9 degrees off where it is, each as wide as
/// a player seen from 450 map units. `None` farther off, where the fast turn stands.
pub fn fine_aim_per_tic(degrees: f32, frame_skip: u32) -> Option<f64> {
    (degrees.abs() <= FAST_TURN_ABOVE_DEGREES)
        .then(|| f64::from(degrees) / f64::from(frame_skip.max(1)))
}

/// Depth-buffer value of a rocket's blast radius (128 map units; the scale of
/// [`crate::perception::OBSTACLE_DEPTH`]): a target nearer than this hurts the shooter too.
pub const BLAST_DEPTH: u8 = 18;

/// Whether a target at `bearing` is close enough to the crosshair to shoot at.
pub fn on_target(bearing: f32) -> bool {
    (bearing * FIELD_OF_VIEW_DEGREES).abs() <= FIRE_WITHIN_DEGREES
}

/// Logit given to ruled-out choices: `exp` of it underflows to exactly 0, yet unlike `-inf`
/// it keeps softmax, log-probabilities and entropy finite (`0 * -inf` is NaN, and a sub-space
/// masked entirely would be all NaN).
pub const MASKED_LOGIT: f32 = -1e9;

/// The allowed choices (`true`) over the whole space, in logit order, for `worker` now:
/// 1. no walking forward into a wall or obstacle directly ahead, and, for every worker but
///    the Attacker (whose "obstacle" may be the enemy it is shooting), no standing there
///    either: it must turn away, as the demonstrator does, and keep turning the way it
///    began ([`MaskInfo::turning_away`]), or it rocks left and right facing the same wall;
/// 2. no firing without a visible enemy; with a splash weapon (rocket launcher, BFG) in
///    hand, only the Attacker fires, and never at something within the blast
///    ([`MaskInfo::blast_near`]): the blast would hit the shooter, and an unaimed rocket
///    at a wall too;
/// 3. no healing (activating the item) at full health, or when the item is known unusable;
///    and only the Tools User may activate items (USE, for doors and switches, stays open to
///    all, or navigation would stall at every door);
/// 4. never drop a weapon or item, never select a weapon slot not owned, nor one out of ammo
///    (the fist/chainsaw slot needs none);
/// 5. when it is known where the enemy is ([`MaskInfo::enemy_bearing`]), the Attacker does
///    not turn away from it nor past it (only the turn of [`turn_toward`] stays open), and
///    fires only with it on the crosshair ([`on_target`]): rule 2's discretion, aimed;
/// 6. likewise, when it is known where the pickup it goes for is
///    ([`MaskInfo::resource_bearing`]), the Resources Collector turns only toward it, unless
///    rule 1 turns it off a wall.
///
/// The first choice of every sub-space (the no-op) is allowed except where rule 1 makes a
/// worker turn, and then only while a turn is left to take, so a sub-space can never be
/// masked entirely.
pub fn action_mask(space: &ActionSpace, worker: Worker, info: &MaskInfo) -> Vec<bool> {
    let mut mask = Vec::with_capacity(space.total());
    for sub in &space.sub_spaces {
        let start = mask.len();
        for (i, choice) in sub.choices.iter().enumerate() {
            mask.push(i == 0 || allowed(&sub.name, &choice.name, worker, info));
        }
        if sub.name == TURN && (must_turn_away(worker, info) || steer_turn(worker, info).is_some())
        {
            mask[start] = false;
        }
        // A space with no turn left to take (say, only right turns after beginning to the
        // left) keeps its no-op.
        if !mask[start..].contains(&true) {
            mask[start] = true;
        }
    }
    mask
}

/// Rule 1's turn: blocked, every worker but the Attacker turns away.
fn must_turn_away(worker: Worker, info: &MaskInfo) -> bool {
    info.obstacle_ahead && worker != Worker::Attacker
}

/// Rule 5's bearing: the Attacker's, when known.
fn aim(worker: Worker, info: &MaskInfo) -> Option<f32> {
    info.enemy_bearing.filter(|_| worker == Worker::Attacker)
}

/// Rules 5 and 6's bearing: the Attacker's enemy, or the Collector's pickup while no wall
/// stands ahead, when known.
fn steer(worker: Worker, info: &MaskInfo) -> Option<f32> {
    match worker {
        Worker::Attacker => info.enemy_bearing,
        Worker::ResourcesCollector if !must_turn_away(worker, info) => info.resource_bearing,
        _ => None,
    }
}

/// Rules 5 and 6's turn, when the target is off the crosshair.
fn steer_turn(worker: Worker, info: &MaskInfo) -> Option<&'static str> {
    steer(worker, info).and_then(|bearing| turn_toward(bearing * FIELD_OF_VIEW_DEGREES))
}

fn allowed(sub_space: &str, choice: &str, worker: Worker, info: &MaskInfo) -> bool {
    if choice == DROP_WEAPON || choice == DROP_ITEM {
        return false;
    }
    match sub_space {
        MOVE => choice != FORWARD || !info.obstacle_ahead,
        TURN if steer(worker, info).is_some() => steer_turn(worker, info) == Some(choice),
        TURN if must_turn_away(worker, info) => match (info.turning_away, Side::of_turn(choice)) {
            (Some(began), Some(side)) => side == began,
            _ => true,
        },
        ATTACK => {
            choice != FIRE
                || (info.enemy_visible
                    && aim(worker, info).is_none_or(on_target)
                    && !(splash_in_hand(&info.hud)
                        && (info.blast_near || worker != Worker::Attacker)))
        }
        TOOL => {
            choice != ACTIVATE_ITEM
                || (worker == Worker::ToolsUser
                    && info.hud.health < FULL_HEALTH
                    && info.usable_item != Some(false))
        }
        // Keep, next and previous weapon name no slot and stay allowed.
        WEAPON => match choice_slot(choice) {
            Some(slot) => weapon_ready(slot, &info.hud),
            None => true,
        },
        _ => true,
    }
}

/// Slots whose weapons explode where they hit: the rocket launcher and the BFG.
pub const SPLASH_SLOTS: [usize; 2] = [5, 7];

fn splash_in_hand(hud: &Hud) -> bool {
    usize::try_from(hud.selected_weapon).is_ok_and(|slot| SPLASH_SLOTS.contains(&slot))
}

/// A slot can be selected when a weapon is owned there with ammo left, or needing none.
fn weapon_ready(slot: usize, hud: &Hud) -> bool {
    let has_ammo = match hud.ammo_for_slot(slot) {
        Some(ammo) => ammo > 0,
        None => true,
    };
    hud.owns(slot) && has_ammo
}

/// Sets every ruled-out logit to [`MASKED_LOGIT`].
pub fn apply_mask(logits: &mut [f32], mask: &[bool]) {
    assert_eq!(logits.len(), mask.len(), "one mask entry per logit");
    for (logit, &ok) in logits.iter_mut().zip(mask) {
        if !ok {
            *logit = MASKED_LOGIT;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::actions::{Choice, SubSpace};
    use crate::perception::{ObjectClass, Sighting};
    use vizdoom::Button;

    /// Fist, pistol with bullets, shotgun without shells; hurt; nothing in view.
    fn info() -> MaskInfo {
        MaskInfo {
            enemy_visible: false,
            obstacle_ahead: false,
            blast_near: false,
            hud: Hud {
                health: 60,
                armor: 0,
                selected_weapon: 2,
                selected_weapon_ammo: 30,
                ammo: [30, 0, 0, 0],
                weapons: [1, 1, 1, 0, 0, 0, 0],
                frags: 0,
            },
            usable_item: None,
            turning_away: None,
            enemy_bearing: None,
            resource_bearing: None,
        }
    }

    fn allowed_in(space: &ActionSpace, mask: &[bool], sub_space: &str, choice: &str) -> bool {
        let at = space
            .sub_spaces
            .iter()
            .position(|s| s.name == sub_space)
            .unwrap();
        let index = space.sub_spaces[at].choice_index(choice).unwrap();
        mask[space.offsets()[at] + index]
    }

    /// The turn choices `worker` may take under `info`.
    fn turns_allowed(space: &ActionSpace, worker: Worker, info: &MaskInfo) -> Vec<&'static str> {
        let mask = action_mask(space, worker, info);
        ["none", "left_fast", "left_slow", "right_slow", "right_fast"]
            .into_iter()
            .filter(|&t| allowed_in(space, &mask, TURN, t))
            .collect()
    }

    #[test]
    fn rule_1_no_walking_into_a_wall() {
        let space = ActionSpace::deathmatch();
        let mut i = info();
        let open = action_mask(&space, Worker::EnemiesNavigator, &i);
        assert!(allowed_in(&space, &open, MOVE, FORWARD));
        assert!(allowed_in(&space, &open, TURN, "none"));
        i.obstacle_ahead = true;
        let blocked = action_mask(&space, Worker::EnemiesNavigator, &i);
        assert!(!allowed_in(&space, &blocked, MOVE, FORWARD));
        assert!(allowed_in(&space, &blocked, MOVE, "backward"));
        assert!(allowed_in(&space, &blocked, "strafe", "left"));
        // Facing the wall it must turn away; every turn stays open.
        assert!(!allowed_in(&space, &blocked, TURN, "none"));
        for turn in ["left_fast", "left_slow", "right_slow", "right_fast"] {
            assert!(allowed_in(&space, &blocked, TURN, turn), "{turn}");
        }
        // Having begun to turn left, it goes on to the left.
        i.turning_away = Some(Side::Left);
        let held = action_mask(&space, Worker::EnemiesNavigator, &i);
        assert!(allowed_in(&space, &held, TURN, "left_fast"));
        assert!(allowed_in(&space, &held, TURN, "left_slow"));
        assert!(!allowed_in(&space, &held, TURN, "right_slow"));
        assert!(!allowed_in(&space, &held, TURN, "right_fast"));
        assert_eq!(Side::of_turn("right_fast"), Some(Side::Right));
        assert_eq!(Side::of_turn("none"), None);
        // The Attacker may hold its aim at what is in front of it.
        let aiming = action_mask(&space, Worker::Attacker, &i);
        assert!(!allowed_in(&space, &aiming, MOVE, FORWARD));
        assert!(allowed_in(&space, &aiming, TURN, "none"));
    }

    #[test]
    fn rule_2_no_firing_without_an_enemy() {
        let space = ActionSpace::deathmatch();
        let mut i = info();
        assert!(!allowed_in(
            &space,
            &action_mask(&space, Worker::Attacker, &i),
            ATTACK,
            FIRE
        ));
        i.enemy_visible = true;
        assert!(allowed_in(
            &space,
            &action_mask(&space, Worker::Attacker, &i),
            ATTACK,
            FIRE
        ));
        // Up close, the pistol fires and the rocket launcher does not.
        i.blast_near = true;
        let fires = |i: &MaskInfo| {
            allowed_in(
                &space,
                &action_mask(&space, Worker::Attacker, i),
                ATTACK,
                FIRE,
            )
        };
        assert!(fires(&i));
        i.hud.selected_weapon = 5;
        assert!(!fires(&i));
        i.blast_near = false;
        assert!(fires(&i), "a rocket at a distant enemy is fine");
        // Only the Attacker fires rockets: another worker's shot is unaimed.
        for worker in [Worker::EnemiesNavigator, Worker::ResourcesCollector] {
            let mask = action_mask(&space, worker, &i);
            assert!(!allowed_in(&space, &mask, ATTACK, FIRE), "{worker:?}");
        }
        i.hud.selected_weapon = 2;
        let mask = action_mask(&space, Worker::EnemiesNavigator, &i);
        assert!(
            allowed_in(&space, &mask, ATTACK, FIRE),
            "the pistol is safe"
        );
    }

    #[test]
    fn rule_3_healing_only_when_hurt_and_only_by_the_tools_user() {
        let space = ActionSpace::deathmatch();
        let mut i = info();
        let tools = action_mask(&space, Worker::ToolsUser, &i);
        assert!(allowed_in(&space, &tools, TOOL, ACTIVATE_ITEM));
        for worker in [
            Worker::Attacker,
            Worker::ResourcesCollector,
            Worker::EnemiesNavigator,
        ] {
            let mask = action_mask(&space, worker, &i);
            assert!(
                !allowed_in(&space, &mask, TOOL, ACTIVATE_ITEM),
                "{worker:?}"
            );
            assert!(
                allowed_in(&space, &mask, TOOL, "use"),
                "{worker:?} opens doors"
            );
        }
        i.usable_item = Some(false);
        let nothing = action_mask(&space, Worker::ToolsUser, &i);
        assert!(!allowed_in(&space, &nothing, TOOL, ACTIVATE_ITEM));
        i.usable_item = Some(true);
        i.hud.health = FULL_HEALTH;
        let full = action_mask(&space, Worker::ToolsUser, &i);
        assert!(!allowed_in(&space, &full, TOOL, ACTIVATE_ITEM));
    }

    #[test]
    fn rule_4_weapons_owned_with_ammo_and_never_a_drop() {
        let space = ActionSpace::deathmatch();
        let mask = action_mask(&space, Worker::Attacker, &info());
        let slots: Vec<bool> = (1..=7)
            .map(|slot| allowed_in(&space, &mask, WEAPON, &format!("slot{slot}")))
            .collect();
        // Fist needs no ammo, pistol has bullets, shotgun has no shells, the rest not owned.
        assert_eq!(slots, [true, true, false, false, false, false, false]);
        assert!(allowed_in(&space, &mask, WEAPON, "keep"));

        let droppy = ActionSpace::for_buttons(&[
            Button::DropSelectedWeapon,
            Button::DropSelectedItem,
            Button::SelectNextWeapon,
        ])
        .unwrap();
        let mask = action_mask(&droppy, Worker::ToolsUser, &info());
        assert_eq!(mask, [true, false, false, true, true]);
    }

    #[test]
    fn rule_5_the_attacker_turns_toward_the_enemy_and_fires_on_target() {
        let space = ActionSpace::deathmatch();
        let mut i = info();
        i.enemy_visible = true;
        let turns = |i: &MaskInfo, worker| turns_allowed(&space, worker, i);
        let fires = |i: &MaskInfo| {
            allowed_in(
                &space,
                &action_mask(&space, Worker::Attacker, i),
                ATTACK,
                FIRE,
            )
        };
        // Without a bearing the policy aims.
        assert_eq!(turns(&i, Worker::Attacker).len(), 5);
        assert!(fires(&i));
        // 30 degrees to the left: turn fast that way, hold fire.
        i.enemy_bearing = Some(-30.0 / FIELD_OF_VIEW_DEGREES);
        assert_eq!(turns(&i, Worker::Attacker), ["left_fast"]);
        assert!(!fires(&i));
        // 10 degrees to the right: slowly.
        i.enemy_bearing = Some(10.0 / FIELD_OF_VIEW_DEGREES);
        assert_eq!(turns(&i, Worker::Attacker), ["right_slow"]);
        // 2 degrees off: on target, hold the aim and fire.
        i.enemy_bearing = Some(-2.0 / FIELD_OF_VIEW_DEGREES);
        assert_eq!(turns(&i, Worker::Attacker), ["none"]);
        assert!(fires(&i));
        // The rule is the Attacker's: the Navigator turns as it likes.
        i.enemy_bearing = Some(-30.0 / FIELD_OF_VIEW_DEGREES);
        assert_eq!(turns(&i, Worker::EnemiesNavigator).len(), 5);
        assert_eq!(turn_toward(-20.0), Some("left_fast"));
        assert_eq!(turn_toward(2.9), None);
        assert!(on_target(0.05) && !on_target(0.06));
    }

    #[test]
    fn rule_6_the_collector_turns_toward_the_pickup_unless_a_wall_is_ahead() {
        let space = ActionSpace::deathmatch();
        let mut i = info();
        let turns = |i: &MaskInfo, worker| turns_allowed(&space, worker, i);
        assert_eq!(turns(&i, Worker::ResourcesCollector).len(), 5);
        i.resource_bearing = Some(25.0 / FIELD_OF_VIEW_DEGREES);
        assert_eq!(turns(&i, Worker::ResourcesCollector), ["right_fast"]);
        i.resource_bearing = Some(-1.0 / FIELD_OF_VIEW_DEGREES);
        assert_eq!(turns(&i, Worker::ResourcesCollector), ["none"]);
        // The pickup is the Collector's alone, and fire is not its business.
        assert_eq!(turns(&i, Worker::EnemiesNavigator).len(), 5);
        assert_eq!(turns(&i, Worker::Attacker).len(), 5);
        // A wall ahead: rule 1 turns it off, either way, the no-op ruled out.
        i.resource_bearing = Some(25.0 / FIELD_OF_VIEW_DEGREES);
        i.obstacle_ahead = true;
        assert_eq!(
            turns(&i, Worker::ResourcesCollector),
            ["left_fast", "left_slow", "right_slow", "right_fast"]
        );
        // Privileged: the needed pickup nearest the crosshair (this HUD lacks weapons).
        let pickup = |class, bearing: f32| Sighting {
            object_id: 2,
            class,
            crosshair_distance: bearing.abs(),
            bearing,
            depth: 30,
            pixels: 40,
        };
        let frame = FrameInfo {
            resources: vec![
                pickup(ObjectClass::Armor, 0.01),
                pickup(ObjectClass::Weapon, -0.2),
            ],
            ..FrameInfo::default()
        };
        let mut full = i.hud;
        full.armor = 100;
        assert_eq!(
            MaskInfo::privileged(&frame, full).resource_bearing,
            Some(-0.2)
        );
        assert_eq!(
            MaskInfo::privileged(&FrameInfo::default(), full).resource_bearing,
            None
        );
    }

    #[test]
    fn the_fine_aim_centres_a_near_target_in_one_step() {
        // 4 degrees right at frame skip 4: 1 a tic, where the slow turn would take 6.
        assert_eq!(fine_aim_per_tic(4.0, 4), Some(1.0));
        assert_eq!(
            fine_aim_per_tic(-2.0, 4),
            Some(-0.5),
            "within the no-turn band too"
        );
        assert_eq!(fine_aim_per_tic(-18.0, 2), Some(-9.0));
        assert_eq!(
            fine_aim_per_tic(18.5, 4),
            None,
            "farther off, the fast turn"
        );
        assert_eq!(
            fine_aim_per_tic(3.0, 0),
            Some(3.0),
            "a zero frame skip is one tic"
        );
    }

    #[test]
    fn the_no_op_survives_even_when_named_like_a_banned_choice() {
        let space = ActionSpace {
            sub_spaces: vec![SubSpace {
                name: ATTACK.to_string(),
                choices: vec![
                    Choice::new(FIRE, &[]),
                    Choice::new("fire_for_real", &[(Button::Attack, 1.0)]),
                ],
            }],
        };
        space.validate().unwrap();
        let mask = action_mask(&space, Worker::Attacker, &info());
        assert_eq!(mask, [true, true]);
        // Under the harshest conditions every sub-space keeps a choice, and all but the
        // turn that rule 1 forces keep their no-op.
        let mut harsh = info();
        harsh.obstacle_ahead = true;
        harsh.hud.weapons = [0; 7];
        let full = ActionSpace::deathmatch();
        for worker in Worker::ALL {
            let mask = action_mask(&full, worker, &harsh);
            assert_eq!(mask.len(), full.total());
            for (sub, at) in full.sub_spaces.iter().zip(full.offsets()) {
                let options = &mask[at..at + sub.choices.len()];
                assert!(options.iter().any(|&ok| ok), "{worker:?} {}", sub.name);
                let forced = sub.name == TURN && worker != Worker::Attacker;
                assert_eq!(mask[at], !forced, "{worker:?} {}", sub.name);
            }
        }
        // A turn sub-space with nothing but its no-op keeps it.
        let lone = ActionSpace {
            sub_spaces: vec![SubSpace {
                name: TURN.to_string(),
                choices: vec![Choice::new("none", &[])],
            }],
        };
        assert_eq!(action_mask(&lone, Worker::EnemiesNavigator, &harsh), [true]);
        // So does one whose only turn goes the other way from the one begun.
        let right_only = ActionSpace {
            sub_spaces: vec![SubSpace {
                name: TURN.to_string(),
                choices: vec![
                    Choice::new("none", &[]),
                    Choice::new("right_fast", &[(Button::TurnLeftRightDelta, 7.5)]),
                ],
            }],
        };
        harsh.turning_away = Some(Side::Left);
        assert_eq!(
            action_mask(&right_only, Worker::EnemiesNavigator, &harsh),
            [true, false]
        );
    }

    #[test]
    fn masks_fit_scenario_spaces_by_name() {
        let basic =
            ActionSpace::for_buttons(&[Button::MoveLeft, Button::MoveRight, Button::Attack])
                .unwrap();
        let mask = action_mask(&basic, Worker::Attacker, &info());
        assert_eq!(mask, [true, true, true, true, false]);
    }

    #[test]
    fn masked_logits_become_a_large_finite_negative() {
        let mut logits = [0.5, 2.0, -1.0];
        apply_mask(&mut logits, &[true, false, true]);
        assert_eq!(logits, [0.5, MASKED_LOGIT, -1.0]);
        assert_eq!((MASKED_LOGIT - 0.5).exp(), 0.0);
        assert!(MASKED_LOGIT.is_finite());
    }

    #[test]
    fn privileged_info_copies_perception() {
        let frame = FrameInfo {
            obstacle_ahead: true,
            ..FrameInfo::default()
        };
        let i = MaskInfo::privileged(&frame, info().hud);
        assert!(i.obstacle_ahead && !i.enemy_visible && i.usable_item.is_none());
        assert!(i.blast_near, "a wall a step away is within the blast");
        // An enemy within a rocket's blast, and one beyond it, in open space.
        let enemy = |depth| Sighting {
            object_id: 1,
            class: ObjectClass::Enemy,
            crosshair_distance: 0.0,
            bearing: 0.0,
            depth,
            pixels: 400,
        };
        for (depth, near) in [(BLAST_DEPTH - 1, true), (BLAST_DEPTH + 10, false)] {
            let frame = FrameInfo {
                enemies: vec![enemy(depth)],
                ..FrameInfo::default()
            };
            let i = MaskInfo::privileged(&frame, info().hud);
            assert_eq!(i.blast_near, near, "depth {depth}");
        }
    }
}
