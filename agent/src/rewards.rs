//! Rewards: the workers' intrinsic rewards (paper Eq 8-11) and the extrinsic reward shared by
//! everyone, shaped from game-variable deltas.

use crate::obs::{Hud, AMMO_CAPACITY};
use crate::options::Worker;
use crate::perception::{FrameInfo, Sighting};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use vizdoom::GameVariable;

/// Eq 8/9 over one kind of sighting: 0 unless something is in view in both frames, then 1 if
/// the largest distance shrank and -1 otherwise (an unchanged distance is "otherwise").
fn closing_in(before: &[Sighting], after: &[Sighting], distance: fn(&Sighting) -> f32) -> f32 {
    if before.is_empty() || after.is_empty() {
        return 0.0;
    }
    let largest = |seen: &[Sighting]| seen.iter().map(distance).fold(f32::NEG_INFINITY, f32::max);
    if largest(before) > largest(after) {
        1.0
    } else {
        -1.0
    }
}

/// Eq 8, literally: with `d_att` the crosshair distances of the enemies in view, 0 if no
/// enemy is in view before or after, 1 if `max_i d_att,i(s) > max_j d_att,j(s')`, else -1.
/// The max makes it track the enemy farthest from the crosshair; with one enemy in view it
/// is simply "the crosshair got closer". A crosshair held still, even on target, earns -1.
pub fn attacker_reward(before: &FrameInfo, after: &FrameInfo) -> f32 {
    closing_in(&before.enemies, &after.enemies, |s| s.crosshair_distance)
}

/// Eq 9, with `d_res` the distance to each resource in view, read as its depth-buffer value:
/// 0 if no resource is in view before or after, 1 if the largest depth shrank, else -1.
pub fn collector_reward(before: &FrameInfo, after: &FrameInfo) -> f32 {
    closing_in(&before.resources, &after.resources, |s| f32::from(s.depth))
}

/// Eq 10: 1 when at least one more enemy is in view than before, else 0.
pub fn navigator_reward(before: &FrameInfo, after: &FrameInfo) -> f32 {
    if after.enemies.len() > before.enemies.len() {
        1.0
    } else {
        0.0
    }
}

/// What a step did for the Tools User.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ToolUse {
    /// Healing took effect: health rose while alive.
    pub used_successfully: bool,
    /// Health or armor fell: we were hit.
    pub injured: bool,
}

impl ToolUse {
    pub fn between(before: &Hud, after: &Hud) -> ToolUse {
        ToolUse {
            used_successfully: before.health > 0 && after.health > before.health,
            injured: after.health < before.health || after.armor < before.armor,
        }
    }
}

/// Eq 11: 1 for a successful use, -1 when injured, 0 otherwise. The cases are read in the
/// paper's order, so a step that both heals and is hit counts as a success: the healing is
/// what the worker did, the hit is the enemy's doing.
pub fn tools_user_reward(used_successfully: bool, injured: bool) -> f32 {
    if used_successfully {
        1.0
    } else if injured {
        -1.0
    } else {
        0.0
    }
}

/// The intrinsic reward of `worker` for one step (Eq 8-11); `tool` only matters to the Tools
/// User. The worker's full reward adds the extrinsic reward: `R^i = R_I^i + R_E`.
pub fn intrinsic_reward(
    worker: Worker,
    before: &FrameInfo,
    after: &FrameInfo,
    tool: ToolUse,
) -> f32 {
    match worker {
        Worker::Attacker => attacker_reward(before, after),
        Worker::ResourcesCollector => collector_reward(before, after),
        Worker::EnemiesNavigator => navigator_reward(before, after),
        Worker::ToolsUser => tools_user_reward(tool.used_successfully, tool.injured),
    }
}

/// The game variables [`extrinsic`] reads, in order. AMMO2/3/5/6 are bullets, shells,
/// rockets and cells (see [`crate::obs::HUD_VARIABLES`]).
pub const EXTRINSIC_VARIABLES: [GameVariable; 17] = [
    GameVariable::Fragcount,
    GameVariable::Deathcount,
    GameVariable::Damagecount,
    GameVariable::DamageTaken,
    GameVariable::Health,
    GameVariable::Armor,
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
];

/// Weights of the extrinsic reward table, each per unit of its game-variable delta.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ExtrinsicRewards {
    /// Per frag gained.
    pub frag: f32,
    /// Per death (a suicide is a death too).
    pub death: f32,
    /// Per frag lost: in deathmatch only a suicide takes a frag away.
    pub suicide: f32,
    /// Per hit point of damage dealt (DAMAGECOUNT).
    pub damage_dealt: f32,
    /// Per hit point of damage taken (DAMAGE_TAKEN).
    pub damage_taken: f32,
    /// Per hit point gained.
    pub health_pickup: f32,
    /// Per armor point gained.
    pub armor_pickup: f32,
    /// Per full capacity of ammo gained (a clip of 10 bullets is 10/200 of one).
    pub ammo_pickup: f32,
    /// Per weapon gained.
    pub weapon_pickup: f32,
}

impl Default for ExtrinsicRewards {
    /// Frags dominate; damage keeps a fight's progress visible; pickups are small nudges.
    fn default() -> ExtrinsicRewards {
        ExtrinsicRewards {
            frag: 1.0,
            death: -1.0,
            suicide: -1.0,
            damage_dealt: 0.005,
            damage_taken: -0.003,
            health_pickup: 0.004,
            armor_pickup: 0.002,
            ammo_pickup: 0.2,
            weapon_pickup: 0.2,
        }
    }
}

/// The extrinsic reward between two readings of [`EXTRINSIC_VARIABLES`] from one episode.
///
/// Frags, deaths and damage count from their counters' deltas. Pickups count only increases
/// of health, armor, ammo and weapons, and only while alive at both readings: a respawn
/// refills health and resets the inventory, and that is no pickup.
pub fn extrinsic(before_vars: &[f64], after_vars: &[f64], table: &ExtrinsicRewards) -> Result<f32> {
    for (what, len) in [
        ("variables before", before_vars.len()),
        ("variables after", after_vars.len()),
    ] {
        if len != EXTRINSIC_VARIABLES.len() {
            return Err(Error::BufferSize {
                what,
                expected: EXTRINSIC_VARIABLES.len(),
                actual: len,
            });
        }
    }
    let delta = |i: usize| (after_vars[i] - before_vars[i]) as f32;
    let gain = |i: usize| delta(i).max(0.0);
    let mut reward = table.frag * gain(0)
        + table.suicide * (-delta(0)).max(0.0)
        + table.death * gain(1)
        + table.damage_dealt * gain(2)
        + table.damage_taken * gain(3);
    if before_vars[4] > 0.0 && after_vars[4] > 0.0 {
        let ammo: f32 = (0..4).map(|k| gain(6 + k) / AMMO_CAPACITY[k] as f32).sum();
        let weapons: f32 = (10..17).map(gain).sum();
        reward += table.health_pickup * gain(4)
            + table.armor_pickup * gain(5)
            + table.ammo_pickup * ammo
            + table.weapon_pickup * weapons;
    }
    Ok(reward)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::ObjectClass;

    fn sighting(class: ObjectClass, crosshair_distance: f32, depth: u8) -> Sighting {
        Sighting {
            object_id: 0,
            class,
            crosshair_distance,
            bearing: crosshair_distance,
            depth,
            pixels: 1,
        }
    }

    fn enemies(distances: &[f32]) -> FrameInfo {
        FrameInfo {
            enemies: distances
                .iter()
                .map(|&d| sighting(ObjectClass::Enemy, d, 100))
                .collect(),
            ..FrameInfo::default()
        }
    }

    fn resources(depths: &[u8]) -> FrameInfo {
        FrameInfo {
            resources: depths
                .iter()
                .map(|&d| sighting(ObjectClass::Ammo, 0.2, d))
                .collect(),
            ..FrameInfo::default()
        }
    }

    #[test]
    fn attacker_is_rewarded_for_bringing_the_crosshair_closer() {
        assert_eq!(attacker_reward(&enemies(&[]), &enemies(&[0.1])), 0.0);
        assert_eq!(attacker_reward(&enemies(&[0.1]), &enemies(&[])), 0.0);
        assert_eq!(attacker_reward(&enemies(&[0.3]), &enemies(&[0.1])), 1.0);
        assert_eq!(attacker_reward(&enemies(&[0.1]), &enemies(&[0.3])), -1.0);
        assert_eq!(attacker_reward(&enemies(&[0.2]), &enemies(&[0.2])), -1.0);
        // Literal max: the nearer enemy got even nearer, but the farthest one drifted off.
        assert_eq!(
            attacker_reward(&enemies(&[0.1, 0.3]), &enemies(&[0.0, 0.35])),
            -1.0
        );
        assert_eq!(
            attacker_reward(&enemies(&[0.1, 0.3]), &enemies(&[0.2, 0.25])),
            1.0
        );
    }

    #[test]
    fn collector_is_rewarded_for_approaching_resources() {
        assert_eq!(collector_reward(&resources(&[]), &resources(&[40])), 0.0);
        assert_eq!(collector_reward(&resources(&[80]), &resources(&[60])), 1.0);
        assert_eq!(collector_reward(&resources(&[60]), &resources(&[80])), -1.0);
        assert_eq!(
            collector_reward(&resources(&[60, 90]), &resources(&[20, 95])),
            -1.0
        );
        // Enemies do not count as resources.
        assert_eq!(collector_reward(&enemies(&[0.1]), &enemies(&[0.0])), 0.0);
    }

    #[test]
    fn navigator_is_rewarded_for_new_enemies_only() {
        assert_eq!(navigator_reward(&enemies(&[]), &enemies(&[0.4])), 1.0);
        assert_eq!(
            navigator_reward(&enemies(&[0.4]), &enemies(&[0.4, 0.2])),
            1.0
        );
        assert_eq!(navigator_reward(&enemies(&[0.4]), &enemies(&[0.1])), 0.0);
        assert_eq!(
            navigator_reward(&enemies(&[0.4, 0.2]), &enemies(&[0.1])),
            0.0
        );
    }

    #[test]
    fn tools_user_reward_prefers_success_over_injury() {
        assert_eq!(tools_user_reward(true, false), 1.0);
        assert_eq!(tools_user_reward(false, true), -1.0);
        assert_eq!(tools_user_reward(true, true), 1.0);
        assert_eq!(tools_user_reward(false, false), 0.0);
    }

    #[test]
    fn tool_use_reads_health_and_armor_changes() {
        let hud = |health, armor| Hud {
            health,
            armor,
            ..Hud::default()
        };
        let healed = ToolUse::between(&hud(30, 0), &hud(55, 0));
        assert!(healed.used_successfully && !healed.injured);
        let hit = ToolUse::between(&hud(30, 50), &hud(30, 40));
        assert!(!hit.used_successfully && hit.injured);
        let respawned = ToolUse::between(&hud(0, 0), &hud(100, 0));
        assert!(!respawned.used_successfully);
    }

    #[test]
    fn intrinsic_reward_dispatches_per_worker() {
        let (before, after) = (enemies(&[0.3]), enemies(&[0.1, 0.05]));
        let hurt = ToolUse {
            used_successfully: false,
            injured: true,
        };
        assert_eq!(
            intrinsic_reward(Worker::Attacker, &before, &after, hurt),
            1.0
        );
        assert_eq!(
            intrinsic_reward(Worker::EnemiesNavigator, &before, &after, hurt),
            1.0
        );
        assert_eq!(
            intrinsic_reward(Worker::ResourcesCollector, &before, &after, hurt),
            0.0
        );
        assert_eq!(
            intrinsic_reward(Worker::ToolsUser, &before, &after, hurt),
            -1.0
        );
    }

    /// Frags 3, deaths 1, damage dealt 200, taken 150, health 80, armor 10, bullets 50, shells
    /// 8, rockets 0, cells 0, fist and pistol and shotgun.
    fn vars() -> Vec<f64> {
        vec![
            3.0, 1.0, 200.0, 150.0, 80.0, 10.0, 50.0, 8.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0,
            0.0,
        ]
    }

    #[test]
    fn extrinsic_rewards_sum_the_weighted_deltas() {
        let table = ExtrinsicRewards::default();
        let mut after = vars();
        after[0] = 4.0; // a frag
        after[2] = 300.0; // 100 damage dealt
        after[3] = 170.0; // 20 damage taken
        after[4] = 85.0; // +5 health (a stimpack 10, minus the hit)
        after[6] = 70.0; // +20 bullets: 0.1 of 200
        after[7] = 28.0; // +20 shells: 0.4 of 50
        after[13] = 1.0; // a chaingun
                         // 1 + 0.005*100 - 0.003*20 + 0.004*5 + 0.2*(0.1+0.4) + 0.2 = 1.76
        let r = extrinsic(&vars(), &after, &table).unwrap();
        assert!((r - 1.76).abs() < 1e-5, "{r}");
    }

    #[test]
    fn deaths_suicides_and_respawns() {
        let table = ExtrinsicRewards::default();
        // A suicide: frags 3 -> 2, deaths 1 -> 2, health 80 -> -20: -1 - 1 - 0.003*100.
        let mut after = vars();
        after[0] = 2.0;
        after[1] = 2.0;
        after[3] = 250.0;
        after[4] = -20.0;
        let r = extrinsic(&vars(), &after, &table).unwrap();
        assert!((r + 2.3).abs() < 1e-5, "{r}");
        // The respawn after it: health and inventory refill, nothing is earned.
        let mut respawned = after.clone();
        respawned[4] = 100.0;
        respawned[6] = 50.0;
        assert_eq!(extrinsic(&after, &respawned, &table).unwrap(), 0.0);
        // Spending ammo costs nothing.
        let mut fired = vars();
        fired[6] = 40.0;
        assert_eq!(extrinsic(&vars(), &fired, &table).unwrap(), 0.0);
        assert!(extrinsic(&vars()[1..], &vars(), &table).is_err());
    }
}
