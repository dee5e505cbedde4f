//! The scripted demonstrator: what a plain FPS player would do in each sub-task, from
//! privileged perception. `d2ah-train demos` lets it play while the labeller tags the states
//! (Eq 2's state-option pairs), and records its actions so that pre-training can also give
//! the workers a start by imitation. Choices are picked by sub-space and choice name, so any
//! space with the deathmatch names works; sub-spaces it does not know stay at their no-op.

use crate::actions::{
    slot_choice, ActionSpace, ATTACK, FIRE, FORWARD, MOVE, STRAFE, TOOL, TURN, USE, WEAPON,
};
use crate::masks::{action_mask, on_target, turn_toward, MaskInfo, FIELD_OF_VIEW_DEGREES};
use crate::obs::Hud;
use crate::options::{resource_needed, Worker};
use crate::perception::{FrameInfo, ObjectClass, OpenWay, Sighting};

/// An enemy nearer than this (depth of 255) is close enough: stop walking at it.
pub const CLOSE_ENEMY_DEPTH: u8 = 12;

/// Weapon slots in order of preference for deathmatch: plasma, chaingun, shotguns, pistol,
/// then the rocket launcher and BFG (their splash kills the shooter up close), then the fist.
pub const WEAPON_PREFERENCE: [usize; 7] = [6, 4, 3, 2, 5, 7, 1];

/// How the demonstrator goes where nothing in view calls it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Route {
    /// Straight on with the odd random slow turn, and off a wall by a coin each step: every
    /// recording of the shipped models.
    Wander,
    /// Along the way that stays open farthest ([`FrameInfo::open_way`]), and off a wall
    /// toward the open side.
    Roam,
}

/// The demonstrator's joint action for `worker`: one choice index per sub-space, always one
/// the rule-based masks allow. `roll` in [0, 1) varies strafing and wandering.
pub fn scripted_action(
    space: &ActionSpace,
    worker: Worker,
    frame: &FrameInfo,
    hud: &Hud,
    roll: f32,
    route: Route,
) -> Vec<usize> {
    let open_way = frame.open_way.filter(|_| route == Route::Roam);
    let mut wanted: Vec<(&str, String)> = Vec::new();
    let target = match worker {
        Worker::Attacker => frame.target_enemy().copied(),
        Worker::ResourcesCollector => collector_target(frame, hud),
        Worker::ToolsUser => nearest_where(&frame.resources, |s| s.class == ObjectClass::Health),
        Worker::EnemiesNavigator => None,
    };
    match target {
        Some(t) => {
            let degrees = t.bearing * FIELD_OF_VIEW_DEGREES;
            if let Some(turn) = turn_toward(degrees) {
                wanted.push((TURN, turn.into()));
            }
            if worker == Worker::Attacker {
                if on_target(t.bearing) {
                    wanted.push((ATTACK, FIRE.into()));
                }
                // Keep moving sideways under fire; close in on far enemies.
                wanted.push((STRAFE, if roll < 0.5 { "left" } else { "right" }.into()));
                if t.depth > CLOSE_ENEMY_DEPTH {
                    wanted.push((MOVE, FORWARD.into()));
                }
            } else {
                wanted.push((MOVE, FORWARD.into()));
                // Straight ahead but blocked: turn off, as the masks require.
                if frame.obstacle_ahead && !wanted.iter().any(|(name, _)| *name == TURN) {
                    wanted.push((TURN, turn_off(open_way, roll).into()));
                }
            }
        }
        None => {
            // Roam: forward along the way that stays open farthest, turning off walls; USE
            // opens the doors met on the way.
            if frame.obstacle_ahead {
                wanted.push((TURN, turn_off(open_way, roll).into()));
                wanted.push((TOOL, USE.into()));
            } else {
                wanted.push((MOVE, FORWARD.into()));
                let beckoning = open_way.filter(OpenWay::beckons);
                if let Some(turn) =
                    beckoning.and_then(|way| turn_toward(way.bearing * FIELD_OF_VIEW_DEGREES))
                {
                    wanted.push((TURN, turn.into()));
                } else if roll < 0.1 {
                    wanted.push((TURN, "left_slow".into()));
                } else if roll > 0.9 {
                    wanted.push((TURN, "right_slow".into()));
                }
            }
        }
    }
    if let Some(slot) = best_weapon(hud) {
        if usize::try_from(hud.selected_weapon).ok() != Some(slot) {
            wanted.push((WEAPON, slot_choice(slot)));
        }
    }
    let allowed = action_mask(space, worker, &MaskInfo::privileged(frame, *hud));
    let mut at = 0;
    space
        .sub_spaces
        .iter()
        .map(|sub| {
            let start = at;
            at += sub.choices.len();
            wanted
                .iter()
                .find(|(name, _)| *name == sub.name)
                .and_then(|(_, choice)| sub.choices.iter().position(|c| &c.name == choice))
                .filter(|&i| allowed[start + i])
                .or_else(|| (0..sub.choices.len()).find(|&i| allowed[start + i]))
                .unwrap_or(0)
        })
        .collect()
}

/// The fast turn off a wall ahead: toward the side where the view stays open farther, so
/// that it keeps one way from step to step (a coin each step rocks it in place); a coin
/// where nothing is deeper than the wall ahead.
fn turn_off(open_way: Option<OpenWay>, roll: f32) -> &'static str {
    let left = open_way
        .filter(|way| way.depth > way.ahead)
        .map_or(roll < 0.5, |way| way.bearing < 0.0);
    if left {
        "left_fast"
    } else {
        "right_fast"
    }
}

/// The pickup the Resources Collector goes for: the needed one nearest the crosshair.
pub fn collector_target(frame: &FrameInfo, hud: &Hud) -> Option<Sighting> {
    nearest_where(&frame.resources, |s| resource_needed(s.class, hud))
}

/// The sighting closest to the crosshair among those `keep` accepts.
fn nearest_where(seen: &[Sighting], keep: impl Fn(&Sighting) -> bool) -> Option<Sighting> {
    crate::perception::nearest_to_crosshair(seen.iter().filter(|s| keep(s))).copied()
}

/// The most preferred weapon owned with ammo left (the fist needs none).
pub fn best_weapon(hud: &Hud) -> Option<usize> {
    WEAPON_PREFERENCE
        .into_iter()
        .find(|&slot| hud.owns(slot) && hud.ammo_for_slot(slot).is_none_or(|ammo| ammo > 0))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seen(class: ObjectClass, bearing: f32, depth: u8) -> Sighting {
        Sighting {
            object_id: 1,
            class,
            crosshair_distance: bearing.abs(),
            bearing,
            depth,
            pixels: 10,
        }
    }

    /// Pistol in hand and a shotgun with shells owned, full health.
    fn hud() -> Hud {
        Hud {
            health: 100,
            armor: 0,
            selected_weapon: 2,
            selected_weapon_ammo: 50,
            ammo: [50, 10, 0, 0],
            weapons: [1, 1, 1, 0, 0, 0, 0],
            frags: 0,
        }
    }

    fn named(space: &ActionSpace, joint: &[usize]) -> Vec<String> {
        space
            .sub_spaces
            .iter()
            .zip(joint)
            .map(|(s, &i)| format!("{}={}", s.name, s.choices[i].name))
            .collect()
    }

    #[test]
    fn attacker_turns_toward_the_enemy_and_fires_only_on_target() {
        let space = ActionSpace::deathmatch();
        let mut frame = FrameInfo::default();
        // 0.3 of the width to the right: 27 degrees, a fast turn, no shot yet.
        frame.enemies.push(seen(ObjectClass::Enemy, 0.3, 40));
        let joint = scripted_action(&space, Worker::Attacker, &frame, &hud(), 0.2, Route::Wander);
        let names = named(&space, &joint);
        assert!(names.contains(&"turn=right_fast".to_string()), "{names:?}");
        assert!(names.contains(&"attack=none".to_string()), "{names:?}");
        assert!(names.contains(&"strafe=left".to_string()), "{names:?}");
        assert!(names.contains(&"move=forward".to_string()), "{names:?}");
        // Switches from the pistol to the shotgun.
        assert!(names.contains(&"weapon=slot3".to_string()), "{names:?}");
        // Nearly centred (1.8 degrees left) and close: fire, no turn, no walking in.
        frame.enemies[0] = seen(ObjectClass::Enemy, -0.02, 5);
        let names = named(
            &space,
            &scripted_action(&space, Worker::Attacker, &frame, &hud(), 0.7, Route::Wander),
        );
        for expected in ["turn=none", "attack=fire", "strafe=right", "move=none"] {
            assert!(names.contains(&expected.to_string()), "{names:?}");
        }
        // 5 degrees to the left: a slow turn.
        frame.enemies[0] = seen(ObjectClass::Enemy, -0.06, 30);
        let names = named(
            &space,
            &scripted_action(&space, Worker::Attacker, &frame, &hud(), 0.7, Route::Wander),
        );
        assert!(names.contains(&"turn=left_slow".to_string()), "{names:?}");
    }

    #[test]
    fn collector_heads_for_needed_resources_only() {
        let space = ActionSpace::deathmatch();
        let mut frame = FrameInfo::default();
        // Health is not needed at full health; the rocket launcher (not owned) is.
        frame.resources.push(seen(ObjectClass::Health, -0.01, 20));
        frame.resources.push(seen(ObjectClass::Weapon, -0.3, 20));
        let names = named(
            &space,
            &scripted_action(
                &space,
                Worker::ResourcesCollector,
                &frame,
                &hud(),
                0.5,
                Route::Wander,
            ),
        );
        assert!(names.contains(&"turn=left_fast".to_string()), "{names:?}");
        assert!(names.contains(&"move=forward".to_string()), "{names:?}");
        assert!(
            names.contains(&"attack=none".to_string()),
            "no enemy, no firing: {names:?}"
        );
    }

    #[test]
    fn navigator_turns_away_from_walls_and_uses_doors() {
        let space = ActionSpace::deathmatch();
        let frame = FrameInfo {
            obstacle_ahead: true,
            ..FrameInfo::default()
        };
        let names = named(
            &space,
            &scripted_action(
                &space,
                Worker::EnemiesNavigator,
                &frame,
                &hud(),
                0.9,
                Route::Wander,
            ),
        );
        for expected in ["move=none", "turn=right_fast", "tool=use"] {
            assert!(names.contains(&expected.to_string()), "{names:?}");
        }
        let open = FrameInfo::default();
        let names = named(
            &space,
            &scripted_action(
                &space,
                Worker::EnemiesNavigator,
                &open,
                &hud(),
                0.5,
                Route::Wander,
            ),
        );
        assert!(names.contains(&"move=forward".to_string()), "{names:?}");
    }

    #[test]
    fn navigator_roams_along_the_open_way() {
        let space = ActionSpace::deathmatch();
        let way = |bearing, depth, ahead| OpenWay {
            bearing,
            depth,
            ahead,
        };
        let navigate = |frame: &FrameInfo, roll, route| {
            named(
                &space,
                &scripted_action(&space, Worker::EnemiesNavigator, frame, &hud(), roll, route),
            )
        };
        let roam = |frame: &FrameInfo, roll| navigate(frame, roll, Route::Roam);
        // A wall 20 ahead and a way on at 27 degrees to the left: walk and turn to it.
        let mut frame = FrameInfo {
            open_way: Some(way(-0.3, 90, 20)),
            ..FrameInfo::default()
        };
        for expected in ["move=forward", "turn=left_fast"] {
            assert!(roam(&frame, 0.5).contains(&expected.to_string()));
        }
        // Open far enough ahead: on as before, the odd slow turn only.
        frame.open_way = Some(way(-0.3, 200, 60));
        assert!(roam(&frame, 0.5).contains(&"turn=none".to_string()));
        // Blocked: off to the open side, whatever the coin says.
        frame.obstacle_ahead = true;
        frame.open_way = Some(way(0.2, 90, 3));
        for roll in [0.05, 0.95] {
            assert!(roam(&frame, roll).contains(&"turn=right_fast".to_string()));
        }
        // Wandering, the same wall is turned off by the coin, the open side unread.
        let wander = navigate(&frame, 0.05, Route::Wander);
        assert!(wander.contains(&"turn=left_fast".to_string()), "{wander:?}");
        // Nothing deeper than the wall: the coin.
        frame.open_way = Some(way(-0.0625, 3, 3));
        assert!(roam(&frame, 0.95).contains(&"turn=right_fast".to_string()));
        assert!(roam(&frame, 0.05).contains(&"turn=left_fast".to_string()));
    }

    #[test]
    fn actions_always_pass_the_masks() {
        let space = ActionSpace::deathmatch();
        let mut frame = FrameInfo {
            obstacle_ahead: true,
            open_way: Some(OpenWay {
                bearing: 0.3,
                depth: 90,
                ahead: 3,
            }),
            ..FrameInfo::default()
        };
        frame.enemies.push(seen(ObjectClass::Enemy, 0.0, 40));
        let mut empty = hud();
        empty.ammo = [0, 0, 0, 0];
        for worker in Worker::ALL {
            for roll in [0.05, 0.5, 0.95] {
                for route in [Route::Wander, Route::Roam] {
                    let joint = scripted_action(&space, worker, &frame, &empty, roll, route);
                    let allowed = action_mask(&space, worker, &MaskInfo::privileged(&frame, empty));
                    for (start, &pick) in space.offsets().iter().zip(&joint) {
                        assert!(
                            allowed[start + pick],
                            "{worker:?} {roll} {route:?}: {joint:?}"
                        );
                    }
                }
            }
        }
        // Out of ammo, the fist is the weapon left.
        assert_eq!(best_weapon(&empty), Some(1));
    }
}
