//! The hierarchy (paper IV-A): the controller picks one of four workers (an option), the
//! worker acts until its option ends, and the controller learns on the semi-MDP of options.

use crate::contract::WORKER_COUNT;
use crate::obs::{AmmoKind, Hud, FULL_HEALTH, WEAPON_SLOTS};
use crate::perception::{FrameInfo, ObjectClass};
use crate::rewards::ToolUse;

/// The four sub-task workers, in `option_logits` order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Worker {
    /// Aims and shoots at a visible enemy.
    Attacker = 0,
    /// Walks to weapons, ammo, health and armor.
    ResourcesCollector = 1,
    /// Explores to find enemies.
    EnemiesNavigator = 2,
    /// The only worker allowed tools: healing, inventory items.
    ToolsUser = 3,
}

impl Worker {
    pub const ALL: [Worker; WORKER_COUNT] = [
        Worker::Attacker,
        Worker::ResourcesCollector,
        Worker::EnemiesNavigator,
        Worker::ToolsUser,
    ];

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn from_index(index: usize) -> Option<Worker> {
        Worker::ALL.get(index).copied()
    }

    /// The name the model card lists.
    pub fn name(self) -> &'static str {
        match self {
            Worker::Attacker => "attacker",
            Worker::ResourcesCollector => "resources_collector",
            Worker::EnemiesNavigator => "enemies_navigator",
            Worker::ToolsUser => "tools_user",
        }
    }

    pub fn from_name(name: &str) -> Option<Worker> {
        Worker::ALL.into_iter().find(|w| w.name() == name)
    }
}

/// One step as the option machinery sees it: privileged perception and the HUD.
#[derive(Debug, Clone, Copy)]
pub struct Situation<'a> {
    pub frame: &'a FrameInfo,
    pub hud: &'a Hud,
}

/// When options end. Counts are worker steps (one agent step is `frame_skip` tics).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Termination {
    /// Before this many steps only a death or `max_steps` ends an option, so the controller
    /// cannot flip workers every step.
    pub min_steps: u32,
    /// Every option ends after this many steps.
    pub max_steps: u32,
}

impl Default for Termination {
    /// Our choice (the paper gives none): at least 4 steps (about 0.5 s at frame skip 4), at
    /// most 64 (about 7 s).
    fn default() -> Termination {
        Termination {
            min_steps: 4,
            max_steps: 64,
        }
    }
}

impl Termination {
    /// Whether `worker`'s option ends after its `steps_in_option`-th step, `before` being the
    /// previous step and `now` the current one. Any option ends at `max_steps` or when the
    /// player dies; from `min_steps` on, each worker also ends on its own event:
    /// - Attacker: no enemy in view any more (left view or killed), or a frag was scored;
    /// - Resources Collector: no resource in view, or an item was picked up;
    /// - Enemies Navigator: an enemy came into view (more enemies than before, as Eq 10);
    /// - Tools User: healing was used (health rose), or there is nothing to use.
    pub fn option_ends(
        &self,
        worker: Worker,
        steps_in_option: u32,
        before: Situation,
        now: Situation,
    ) -> bool {
        let died = now.hud.health <= 0 && before.hud.health > 0;
        if steps_in_option >= self.max_steps || died {
            return true;
        }
        if steps_in_option < self.min_steps {
            return false;
        }
        match worker {
            Worker::Attacker => !now.frame.enemy_visible() || now.hud.frags > before.hud.frags,
            Worker::ResourcesCollector => {
                now.frame.resources.is_empty() || picked_up(before.hud, now.hud)
            }
            Worker::EnemiesNavigator => now.frame.enemies.len() > before.frame.enemies.len(),
            Worker::ToolsUser => {
                ToolUse::between(before.hud, now.hud).used_successfully
                    || !healing_available(now.frame, now.hud)
            }
        }
    }
}

/// Whether anything was picked up between two steps: more health, armor, ammo or weapons.
/// (Health rising from a respawn is not a pickup, so a death in between is excluded.)
pub fn picked_up(before: &Hud, now: &Hud) -> bool {
    if before.health <= 0 {
        return false;
    }
    now.health > before.health
        || now.armor > before.armor
        || now.ammo.iter().zip(&before.ammo).any(|(n, b)| n > b)
        || now.weapons.iter().zip(&before.weapons).any(|(n, b)| n > b)
}

/// The controller's semi-MDP transition for an option that lasted `k = rewards.len()` steps:
/// `R = sum of the extrinsic rewards during the option` (the paper's R^c, not discounted
/// inside the option) and `discount = gamma^k`.
///
/// The controller's GAE then runs over options instead of steps: `delta = R + discount *
/// V(s_next) - V(s)` and `A = delta + discount * lambda * A_next`, i.e. `gamma^k` replaces
/// `gamma` both in the TD target and in the lambda trace (0 at an episode end).
pub fn controller_transition(rewards_during_option: &[f32], gamma: f32) -> (f32, f32) {
    let total = rewards_during_option.iter().sum();
    let steps = i32::try_from(rewards_during_option.len()).unwrap_or(i32::MAX);
    (total, gamma.powi(steps))
}

/// Health under which healing comes first (Tools User) rather than general collecting.
pub const LOW_HEALTH: i32 = 50;
/// Ammo of a type counts as low under this fraction of its capacity.
pub const LOW_AMMO_FRACTION: f32 = 0.5;

/// Whether healing is there to use: a health item in view while not at full health (Doom
/// does not let a full-health player pick up health).
pub fn healing_available(frame: &FrameInfo, hud: &Hud) -> bool {
    hud.health < FULL_HEALTH && frame.sees(ObjectClass::Health)
}

/// Whether a resource of `class` would help now: health below full, armor below 100, ammo
/// low for a weapon owned (under [`LOW_AMMO_FRACTION`] of capacity), a weapon slot from 2 to
/// 7 still empty.
pub fn resource_needed(class: ObjectClass, hud: &Hud) -> bool {
    match class {
        ObjectClass::Health => hud.health < FULL_HEALTH,
        ObjectClass::Armor => hud.armor < 100,
        ObjectClass::Ammo => (2..=WEAPON_SLOTS).any(|slot| {
            hud.owns(slot)
                && AmmoKind::for_slot(slot).is_some_and(|kind| {
                    (hud.ammo[kind as usize] as f32) < LOW_AMMO_FRACTION * kind.capacity() as f32
                })
        }),
        ObjectClass::Weapon => (2..=WEAPON_SLOTS).any(|slot| !hud.owns(slot)),
        ObjectClass::Enemy | ObjectClass::Other => false,
    }
}

/// The scripted labeller for demonstrations (Eq 2 pre-training), from privileged perception:
/// an enemy in view -> Attacker; low health with healing available -> Tools User; a needed
/// resource in view -> Resources Collector; otherwise Enemies Navigator.
pub fn label_option(frame: &FrameInfo, hud: &Hud) -> Worker {
    if frame.enemy_visible() {
        Worker::Attacker
    } else if hud.health < LOW_HEALTH && healing_available(frame, hud) {
        Worker::ToolsUser
    } else if frame
        .resources
        .iter()
        .any(|s| resource_needed(s.class, hud))
    {
        Worker::ResourcesCollector
    } else {
        Worker::EnemiesNavigator
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::Sighting;

    fn seen(class: ObjectClass) -> Sighting {
        Sighting {
            object_id: 1,
            class,
            crosshair_distance: 0.1,
            bearing: 0.1,
            depth: 50,
            pixels: 4,
        }
    }

    fn frame(classes: &[ObjectClass]) -> FrameInfo {
        let mut info = FrameInfo::default();
        for &class in classes {
            if class == ObjectClass::Enemy {
                info.enemies.push(seen(class));
            } else {
                info.resources.push(seen(class));
            }
        }
        info
    }

    /// Fist, pistol and shotgun, plenty of bullets and shells, full health.
    fn hud() -> Hud {
        Hud {
            health: 100,
            armor: 0,
            selected_weapon: 2,
            selected_weapon_ammo: 150,
            ammo: [150, 40, 0, 0],
            weapons: [1, 1, 1, 0, 0, 0, 0],
            frags: 0,
        }
    }

    const RULES: Termination = Termination {
        min_steps: 2,
        max_steps: 10,
    };

    fn ends(
        worker: Worker,
        steps: u32,
        before: (&FrameInfo, &Hud),
        now: (&FrameInfo, &Hud),
    ) -> bool {
        let before = Situation {
            frame: before.0,
            hud: before.1,
        };
        let now = Situation {
            frame: now.0,
            hud: now.1,
        };
        RULES.option_ends(worker, steps, before, now)
    }

    #[test]
    fn workers_round_trip_by_index_and_name() {
        for (i, w) in Worker::ALL.into_iter().enumerate() {
            assert_eq!(w.index(), i);
            assert_eq!(Worker::from_index(i), Some(w));
            assert_eq!(Worker::from_name(w.name()), Some(w));
        }
        assert_eq!(Worker::from_index(WORKER_COUNT), None);
        assert_eq!(Worker::ToolsUser.name(), "tools_user");
    }

    #[test]
    fn controller_sums_rewards_and_discounts_by_option_length() {
        let (r, discount) = controller_transition(&[1.0, 0.0, -0.5], 0.9);
        assert!((r - 0.5).abs() < 1e-6);
        assert!((discount - 0.729).abs() < 1e-6);
        assert_eq!(controller_transition(&[], 0.99), (0.0, 1.0));
    }

    #[test]
    fn every_option_ends_at_max_steps_and_on_death_only_then_before_min() {
        let enemy = frame(&[ObjectClass::Enemy]);
        let h = hud();
        let mut dead = hud();
        dead.health = 0;
        for w in Worker::ALL {
            assert!(ends(w, 10, (&enemy, &h), (&enemy, &h)), "{w:?}");
            assert!(ends(w, 1, (&enemy, &h), (&enemy, &dead)), "{w:?}");
        }
        // The attacker's enemy is gone, but the option is younger than min_steps.
        let empty = frame(&[]);
        assert!(!ends(Worker::Attacker, 1, (&enemy, &h), (&empty, &h)));
        assert!(ends(Worker::Attacker, 2, (&enemy, &h), (&empty, &h)));
    }

    #[test]
    fn attacker_ends_when_the_enemy_is_gone_or_fragged() {
        let enemy = frame(&[ObjectClass::Enemy]);
        let h = hud();
        assert!(!ends(Worker::Attacker, 3, (&enemy, &h), (&enemy, &h)));
        let mut scored = hud();
        scored.frags = 1;
        assert!(ends(Worker::Attacker, 3, (&enemy, &h), (&enemy, &scored)));
        assert!(ends(Worker::Attacker, 3, (&enemy, &h), (&frame(&[]), &h)));
    }

    #[test]
    fn collector_ends_on_pickup_or_nothing_in_view() {
        let ammo = frame(&[ObjectClass::Ammo]);
        let h = hud();
        assert!(!ends(
            Worker::ResourcesCollector,
            3,
            (&ammo, &h),
            (&ammo, &h)
        ));
        let mut richer = hud();
        richer.ammo[1] += 4;
        assert!(ends(
            Worker::ResourcesCollector,
            3,
            (&ammo, &h),
            (&ammo, &richer)
        ));
        let mut armed = hud();
        armed.weapons[3] = 1;
        assert!(ends(
            Worker::ResourcesCollector,
            3,
            (&ammo, &h),
            (&ammo, &armed)
        ));
        assert!(ends(
            Worker::ResourcesCollector,
            3,
            (&ammo, &h),
            (&frame(&[]), &h)
        ));
        // Spending ammo is no pickup, nor is a respawn's fresh health.
        let mut spent = hud();
        spent.ammo[0] -= 1;
        assert!(!picked_up(&h, &spent));
        let mut dead = hud();
        dead.health = -5;
        assert!(!picked_up(&dead, &h));
    }

    #[test]
    fn navigator_ends_when_an_enemy_comes_into_view() {
        let none = frame(&[]);
        let one = frame(&[ObjectClass::Enemy]);
        let two = frame(&[ObjectClass::Enemy, ObjectClass::Enemy]);
        let h = hud();
        assert!(!ends(Worker::EnemiesNavigator, 3, (&none, &h), (&none, &h)));
        assert!(ends(Worker::EnemiesNavigator, 3, (&none, &h), (&one, &h)));
        assert!(!ends(Worker::EnemiesNavigator, 3, (&one, &h), (&one, &h)));
        assert!(ends(Worker::EnemiesNavigator, 3, (&one, &h), (&two, &h)));
    }

    #[test]
    fn tools_user_ends_after_healing_or_with_nothing_to_use() {
        let medikit = frame(&[ObjectClass::Health]);
        let mut hurt = hud();
        hurt.health = 30;
        assert!(!ends(
            Worker::ToolsUser,
            3,
            (&medikit, &hurt),
            (&medikit, &hurt)
        ));
        let mut healed = hurt;
        healed.health = 55;
        assert!(ends(
            Worker::ToolsUser,
            3,
            (&medikit, &hurt),
            (&medikit, &healed)
        ));
        assert!(ends(
            Worker::ToolsUser,
            3,
            (&medikit, &hurt),
            (&frame(&[]), &hurt)
        ));
        // At full health a medikit cannot be used.
        assert!(ends(
            Worker::ToolsUser,
            3,
            (&medikit, &hud()),
            (&medikit, &hud())
        ));
    }

    #[test]
    fn labeller_follows_the_priority_of_sub_tasks() {
        let mut hurt = hud();
        hurt.health = 30;
        let everything = frame(&[ObjectClass::Enemy, ObjectClass::Health]);
        assert_eq!(label_option(&everything, &hurt), Worker::Attacker);
        let medikit = frame(&[ObjectClass::Health]);
        assert_eq!(label_option(&medikit, &hurt), Worker::ToolsUser);
        // Moderately hurt: the medikit is still needed, but it is collecting, not healing.
        let mut scratched = hud();
        scratched.health = 80;
        assert_eq!(
            label_option(&medikit, &scratched),
            Worker::ResourcesCollector
        );
        // Full health and plenty of ammo: medikits and ammo are not needed, weapons are.
        assert_eq!(label_option(&medikit, &hud()), Worker::EnemiesNavigator);
        assert_eq!(
            label_option(&frame(&[ObjectClass::Ammo]), &hud()),
            Worker::EnemiesNavigator
        );
        assert_eq!(
            label_option(&frame(&[ObjectClass::Weapon]), &hud()),
            Worker::ResourcesCollector
        );
        let mut low_shells = hud();
        low_shells.ammo[1] = 5;
        assert_eq!(
            label_option(&frame(&[ObjectClass::Ammo]), &low_shells),
            Worker::ResourcesCollector
        );
        assert_eq!(label_option(&frame(&[]), &hurt), Worker::EnemiesNavigator);
    }

    #[test]
    fn resource_needs_follow_the_hud() {
        let mut full = hud();
        full.weapons = [1; WEAPON_SLOTS];
        full.ammo = [200, 50, 50, 300];
        full.armor = 100;
        for class in [
            ObjectClass::Health,
            ObjectClass::Armor,
            ObjectClass::Ammo,
            ObjectClass::Weapon,
        ] {
            assert!(!resource_needed(class, &full), "{class:?}");
        }
        // Low cells matter only once a cell weapon is owned.
        let mut no_cells = hud();
        no_cells.ammo = [200, 50, 50, 0];
        assert!(!resource_needed(ObjectClass::Ammo, &no_cells));
        no_cells.weapons[5] = 1;
        assert!(resource_needed(ObjectClass::Ammo, &no_cells));
    }
}
