//! The factorized action space `A = A_1 x ... x A_M` (paper IV-A) as plain data.
//!
//! Each sub-space holds mutually exclusive choices (forward or backward), sub-spaces are
//! orthogonal (moving and turning at once). A worker outputs one logit slice per sub-space and
//! picks one choice in each; [`ActionSpace::decode`] turns the picks into the engine's action
//! vector. The space is stored in the model card, so the bot decodes exactly what was trained.

use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use vizdoom::Button;

/// Sub-space names the masks look for.
pub const MOVE: &str = "move";
pub const STRAFE: &str = "strafe";
pub const TURN: &str = "turn";
pub const LOOK: &str = "look";
pub const FLY: &str = "fly";
pub const ATTACK: &str = "attack";
pub const TOOL: &str = "tool";
pub const WEAPON: &str = "weapon";
pub const ITEM: &str = "item";
pub const DROP: &str = "drop";

/// Choice names the masks look for.
pub const NONE: &str = "none";
pub const KEEP: &str = "keep";
pub const FORWARD: &str = "forward";
pub const BACKWARD: &str = "backward";
pub const FIRE: &str = "fire";
pub const USE: &str = "use";
pub const ACTIVATE_ITEM: &str = "activate_item";
pub const DROP_WEAPON: &str = "drop_weapon";
pub const DROP_ITEM: &str = "drop_item";

/// The weapon sub-space's choice that selects weapon slot `slot` (`slot1`..`slot7`).
pub fn slot_choice(slot: usize) -> String {
    format!("slot{slot}")
}

/// The slot a weapon choice name selects (`slot3` is 3).
pub fn choice_slot(name: &str) -> Option<usize> {
    name.strip_prefix("slot")?.parse().ok()
}

/// Degrees per tic of a fast turn. The engine applies a delta button's value on every tic it
/// is held, so at frame skip 4 one step turns 30 degrees: a half turn in six steps (0.7 s),
/// about Doom's keyboard run-turn (1280/65536 of a circle, 7 degrees, per tic).
pub const TURN_FAST_DEGREES: f64 = 7.5;
/// Degrees per tic of a slow (aiming) turn: 6 degrees per step at frame skip 4, about the width
/// of a player (radius 16) seen from 300 map units.
pub const TURN_SLOW_DEGREES: f64 = 1.5;
/// Delta values that reproduce a plain (walking) key press when a scenario gives only delta
/// buttons: Doom's forwardmove 0x19, sidemove 0x18, flyspeed 256; look in degrees per tic.
const MOVE_DELTA: f64 = 25.0;
const STRAFE_DELTA: f64 = 24.0;
const FLY_DELTA: f64 = 256.0;
const LOOK_DELTA_DEGREES: f64 = 2.0;

/// One choice of a sub-space: the buttons it presses, with their values (1 for ordinary
/// buttons; a signed amount for delta buttons, e.g. positive TURN_LEFT_RIGHT_DELTA turns right).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Choice {
    pub name: String,
    #[serde(with = "presses_by_name")]
    pub presses: Vec<(Button, f64)>,
}

/// Mutually exclusive choices; the first presses nothing, so masks can always fall back to it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SubSpace {
    pub name: String,
    pub choices: Vec<Choice>,
}

/// The whole factorized space, in logit order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionSpace {
    pub sub_spaces: Vec<SubSpace>,
}

/// Buttons travel in the model card by their engine names, as in `.cfg` files.
mod presses_by_name {
    use serde::de::Error as _;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use vizdoom::Button;

    pub fn serialize<S: Serializer>(
        presses: &[(Button, f64)],
        serializer: S,
    ) -> std::result::Result<S::Ok, S::Error> {
        let named: Vec<(&str, f64)> = presses.iter().map(|(b, v)| (b.name(), *v)).collect();
        named.serialize(serializer)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(
        deserializer: D,
    ) -> std::result::Result<Vec<(Button, f64)>, D::Error> {
        let named = Vec::<(String, f64)>::deserialize(deserializer)?;
        named
            .into_iter()
            .map(|(name, value)| match Button::from_name(&name) {
                Some(button) => Ok((button, value)),
                None => Err(D::Error::custom(format!("unknown button `{name}`"))),
            })
            .collect()
    }
}

impl Choice {
    pub fn new(name: &str, presses: &[(Button, f64)]) -> Choice {
        Choice {
            name: name.to_string(),
            presses: presses.to_vec(),
        }
    }

    fn noop(name: &str) -> Choice {
        Choice::new(name, &[])
    }
}

impl SubSpace {
    pub fn new(name: &str, choices: Vec<Choice>) -> SubSpace {
        SubSpace {
            name: name.to_string(),
            choices,
        }
    }

    /// Index of the choice called `name`.
    pub fn choice_index(&self, name: &str) -> Option<usize> {
        self.choices.iter().position(|c| c.name == name)
    }
}

impl ActionSpace {
    /// The full deathmatch space (24 choices over 6 sub-spaces): move, strafe, turn, attack,
    /// tool (USE opens doors and presses switches, ACTIVATE_SELECTED_ITEM uses the selected
    /// inventory item) and weapon slot selection. There is deliberately no drop action.
    pub fn deathmatch() -> ActionSpace {
        let press = |name: &str, button: Button| Choice::new(name, &[(button, 1.0)]);
        let turn =
            |name: &str, degrees: f64| Choice::new(name, &[(Button::TurnLeftRightDelta, degrees)]);
        let weapons = [
            Button::SelectWeapon1,
            Button::SelectWeapon2,
            Button::SelectWeapon3,
            Button::SelectWeapon4,
            Button::SelectWeapon5,
            Button::SelectWeapon6,
            Button::SelectWeapon7,
        ];
        let mut weapon = vec![Choice::noop(KEEP)];
        for (i, button) in weapons.into_iter().enumerate() {
            weapon.push(press(&slot_choice(i + 1), button));
        }
        ActionSpace {
            sub_spaces: vec![
                SubSpace::new(
                    MOVE,
                    vec![
                        Choice::noop(NONE),
                        press(FORWARD, Button::MoveForward),
                        press(BACKWARD, Button::MoveBackward),
                    ],
                ),
                SubSpace::new(
                    STRAFE,
                    vec![
                        Choice::noop(NONE),
                        press("left", Button::MoveLeft),
                        press("right", Button::MoveRight),
                    ],
                ),
                SubSpace::new(
                    TURN,
                    vec![
                        Choice::noop(NONE),
                        turn("left_fast", -TURN_FAST_DEGREES),
                        turn("left_slow", -TURN_SLOW_DEGREES),
                        turn("right_slow", TURN_SLOW_DEGREES),
                        turn("right_fast", TURN_FAST_DEGREES),
                    ],
                ),
                SubSpace::new(
                    ATTACK,
                    vec![Choice::noop(NONE), press(FIRE, Button::Attack)],
                ),
                SubSpace::new(
                    TOOL,
                    vec![
                        Choice::noop(NONE),
                        press(USE, Button::Use),
                        press(ACTIVATE_ITEM, Button::ActivateSelectedItem),
                    ],
                ),
                SubSpace::new(WEAPON, weapon),
            ],
        }
    }

    /// A factorized space over exactly a scenario's buttons, so standard scenarios train with
    /// their own button lists. Mutually exclusive buttons share a sub-space (forward/backward,
    /// strafe left/right, turn left/right, look up/down, fly up/down, the weapon selections,
    /// item next/prev, the two drops, USE with ACTIVATE_SELECTED_ITEM); any other button gets
    /// a `{none, <button>}` sub-space. Delta buttons get graded choices (turn: the deathmatch
    /// speeds) and share their axis's name unless that axis's ordinary buttons are also in the
    /// list, in which case they are called `<axis>_delta`. Sub-spaces come in the order their
    /// first button appears in `buttons`.
    pub fn for_buttons(buttons: &[Button]) -> Result<ActionSpace> {
        if buttons.is_empty() {
            return Err(Error::NoButtons);
        }
        let mut seen = HashSet::new();
        let mut sub_spaces: Vec<SubSpace> = Vec::new();
        for &button in buttons {
            if !seen.insert(button) {
                return Err(Error::DuplicateButton(button.name().to_string()));
            }
            let (name, choices) = placement(button, buttons);
            let at = match sub_spaces.iter().position(|s| s.name == name) {
                Some(at) => at,
                None => {
                    let noop = if name == WEAPON { KEEP } else { NONE };
                    sub_spaces.push(SubSpace::new(&name, vec![Choice::noop(noop)]));
                    sub_spaces.len() - 1
                }
            };
            sub_spaces[at].choices.extend(choices);
        }
        let space = ActionSpace { sub_spaces };
        space.validate()?;
        Ok(space)
    }

    /// Checks the space is usable: at least one sub-space, no empty sub-space, unique
    /// sub-space names and unique choice names within each, a first choice that presses
    /// nothing (the no-op the masks fall back to), finite non-zero press values.
    ///
    /// Two sub-spaces may press the same button, even with opposite meaning (one forward, the
    /// other backward): [`ActionSpace::decode`] then combines them as documented there.
    pub fn validate(&self) -> Result<()> {
        if self.sub_spaces.is_empty() {
            return Err(Error::NoSubSpaces);
        }
        let mut names = HashSet::new();
        for sub in &self.sub_spaces {
            if !names.insert(sub.name.as_str()) {
                return Err(Error::DuplicateName {
                    what: "sub-space",
                    name: sub.name.clone(),
                });
            }
            let Some(first) = sub.choices.first() else {
                return Err(Error::EmptySubSpace(sub.name.clone()));
            };
            if !first.presses.is_empty() {
                return Err(Error::FirstChoiceNotNoop {
                    sub_space: sub.name.clone(),
                    choice: first.name.clone(),
                });
            }
            let mut choices = HashSet::new();
            for choice in &sub.choices {
                if !choices.insert(choice.name.as_str()) {
                    return Err(Error::DuplicateName {
                        what: "choice",
                        name: format!("{}.{}", sub.name, choice.name),
                    });
                }
                for &(button, value) in &choice.presses {
                    if !value.is_finite() || value == 0.0 {
                        return Err(Error::BadPress {
                            sub_space: sub.name.clone(),
                            choice: choice.name.clone(),
                            button: button.name().to_string(),
                            value,
                        });
                    }
                }
            }
        }
        Ok(())
    }

    /// The engine's available buttons: every pressed button once, in order of first use.
    pub fn buttons(&self) -> Vec<Button> {
        let mut out: Vec<Button> = Vec::new();
        for choice in self.sub_spaces.iter().flat_map(|s| &s.choices) {
            for &(button, _) in &choice.presses {
                if !out.contains(&button) {
                    out.push(button);
                }
            }
        }
        out
    }

    /// Where `button` sits in a [`ActionSpace::decode`] output, if the space presses it.
    pub fn button_index(&self, button: Button) -> Option<usize> {
        self.buttons().iter().position(|b| *b == button)
    }

    /// Degrees turned per tic (positive: to the right) by `buttons`, a [`ActionSpace::decode`]
    /// output: the value of the delta turn button, 0 without one.
    pub fn turn_degrees(&self, buttons: &[f64]) -> f64 {
        self.button_index(Button::TurnLeftRightDelta)
            .map_or(0.0, |at| buttons[at])
    }

    /// Sets the delta turn button of `buttons` (a [`ActionSpace::decode`] output) to
    /// `degrees_per_tic`; `false`, leaving them as they are, for a space without one.
    pub fn set_turn(&self, buttons: &mut [f64], degrees_per_tic: f64) -> bool {
        let at = self.button_index(Button::TurnLeftRightDelta);
        if let Some(at) = at {
            buttons[at] = degrees_per_tic;
        }
        at.is_some()
    }

    /// For each sub-space, each choice's counterpart in a left-right mirrored world: a
    /// choice named `left...` and the one named `right...` after it swap, every other
    /// choice stays. What a demonstration teaches about a view, mirrored, teaches about the
    /// mirror image of that view.
    pub fn mirror_choices(&self) -> Vec<Vec<usize>> {
        let swapped = |name: &str| {
            if let Some(rest) = name.strip_prefix("left") {
                format!("right{rest}")
            } else if let Some(rest) = name.strip_prefix("right") {
                format!("left{rest}")
            } else {
                name.to_string()
            }
        };
        self.sub_spaces
            .iter()
            .map(|s| {
                s.choices
                    .iter()
                    .enumerate()
                    .map(|(c, choice)| {
                        let mirror = swapped(&choice.name);
                        s.choices.iter().position(|o| o.name == mirror).unwrap_or(c)
                    })
                    .collect()
            })
            .collect()
    }

    /// `A`: the number of logits one worker outputs.
    pub fn total(&self) -> usize {
        self.sub_spaces.iter().map(|s| s.choices.len()).sum()
    }

    /// Where each sub-space's logits start.
    pub fn offsets(&self) -> Vec<usize> {
        let mut at = 0;
        self.sub_spaces
            .iter()
            .map(|s| {
                let start = at;
                at += s.choices.len();
                start
            })
            .collect()
    }

    /// The engine action vector (over [`ActionSpace::buttons`]) for one choice per sub-space.
    /// Where several chosen presses hit one button, ordinary buttons stay pressed (the largest
    /// value wins) and delta buttons add up (two turns turn by their sum).
    pub fn decode(&self, joint: &[usize]) -> Result<Vec<f64>> {
        self.check_joint(joint)?;
        let buttons = self.buttons();
        let mut out = vec![0.0; buttons.len()];
        for (sub, &pick) in self.sub_spaces.iter().zip(joint) {
            for &(button, value) in &sub.choices[pick].presses {
                let at = buttons
                    .iter()
                    .position(|&b| b == button)
                    .unwrap_or_default();
                out[at] = if button.is_delta() {
                    out[at] + value
                } else {
                    out[at].max(value)
                };
            }
        }
        Ok(out)
    }

    /// The best allowed choice in every sub-space (play-time greedy policy).
    pub fn greedy(&self, logits: &[f32], mask: &[bool]) -> Result<Vec<usize>> {
        self.check_logits(logits, mask)?;
        Ok(self
            .slices(logits, mask)
            .map(|(l, m)| masked_argmax(l, m))
            .collect())
    }

    /// One sampled choice per sub-space, given one uniform in [0, 1) per sub-space.
    pub fn sample(&self, logits: &[f32], mask: &[bool], uniforms: &[f32]) -> Result<Vec<usize>> {
        self.check_logits(logits, mask)?;
        self.check_joint_len(uniforms.len())?;
        Ok(self
            .slices(logits, mask)
            .zip(uniforms)
            .map(|((l, m), &u)| masked_sample(l, m, u))
            .collect())
    }

    fn slices<'a>(
        &'a self,
        logits: &'a [f32],
        mask: &'a [bool],
    ) -> impl Iterator<Item = (&'a [f32], &'a [bool])> + 'a {
        self.offsets()
            .into_iter()
            .zip(&self.sub_spaces)
            .map(move |(at, sub)| {
                let end = at + sub.choices.len();
                (&logits[at..end], &mask[at..end])
            })
    }

    fn check_logits(&self, logits: &[f32], mask: &[bool]) -> Result<()> {
        for (what, len) in [("action logits", logits.len()), ("action mask", mask.len())] {
            if len != self.total() {
                return Err(Error::BufferSize {
                    what,
                    expected: self.total(),
                    actual: len,
                });
            }
        }
        Ok(())
    }

    fn check_joint_len(&self, len: usize) -> Result<()> {
        if len == self.sub_spaces.len() {
            Ok(())
        } else {
            Err(Error::JointArity {
                expected: self.sub_spaces.len(),
                actual: len,
            })
        }
    }

    fn check_joint(&self, joint: &[usize]) -> Result<()> {
        self.check_joint_len(joint.len())?;
        for (sub, &pick) in self.sub_spaces.iter().zip(joint) {
            if pick >= sub.choices.len() {
                return Err(Error::ChoiceOutOfRange {
                    sub_space: sub.name.clone(),
                    index: pick,
                    len: sub.choices.len(),
                });
            }
        }
        Ok(())
    }
}

/// The sub-space a scenario button joins and the choices it adds there.
fn placement(button: Button, all: &[Button]) -> (String, Vec<Choice>) {
    use Button as B;
    let press = |name: &str| vec![Choice::new(name, &[(button, 1.0)])];
    let graded = |pairs: &[(&str, f64)]| -> Vec<Choice> {
        pairs
            .iter()
            .map(|&(name, value)| Choice::new(name, &[(button, value)]))
            .collect()
    };
    // A delta axis keeps the plain name unless the axis's ordinary buttons claim it.
    let delta_axis = |axis: &str, pair: [Button; 2]| {
        if pair.iter().any(|b| all.contains(b)) {
            format!("{axis}_delta")
        } else {
            axis.to_string()
        }
    };
    match button {
        B::MoveForward => (MOVE.into(), press(FORWARD)),
        B::MoveBackward => (MOVE.into(), press(BACKWARD)),
        B::MoveLeft => (STRAFE.into(), press("left")),
        B::MoveRight => (STRAFE.into(), press("right")),
        B::TurnLeft => (TURN.into(), press("left")),
        B::TurnRight => (TURN.into(), press("right")),
        B::LookUp => (LOOK.into(), press("up")),
        B::LookDown => (LOOK.into(), press("down")),
        B::MoveUp => (FLY.into(), press("up")),
        B::MoveDown => (FLY.into(), press("down")),
        B::Attack => (ATTACK.into(), press(FIRE)),
        B::Use => (TOOL.into(), press(USE)),
        B::ActivateSelectedItem => (TOOL.into(), press(ACTIVATE_ITEM)),
        B::SelectNextWeapon => (WEAPON.into(), press("next_weapon")),
        B::SelectPrevWeapon => (WEAPON.into(), press("prev_weapon")),
        B::SelectNextItem => (ITEM.into(), press("next_item")),
        B::SelectPrevItem => (ITEM.into(), press("prev_item")),
        B::DropSelectedWeapon => (DROP.into(), press(DROP_WEAPON)),
        B::DropSelectedItem => (DROP.into(), press(DROP_ITEM)),
        B::TurnLeftRightDelta => (
            delta_axis(TURN, [B::TurnLeft, B::TurnRight]),
            graded(&[
                ("left_fast", -TURN_FAST_DEGREES),
                ("left_slow", -TURN_SLOW_DEGREES),
                ("right_slow", TURN_SLOW_DEGREES),
                ("right_fast", TURN_FAST_DEGREES),
            ]),
        ),
        B::MoveForwardBackwardDelta => (
            delta_axis(MOVE, [B::MoveForward, B::MoveBackward]),
            graded(&[(FORWARD, MOVE_DELTA), (BACKWARD, -MOVE_DELTA)]),
        ),
        B::MoveLeftRightDelta => (
            delta_axis(STRAFE, [B::MoveLeft, B::MoveRight]),
            graded(&[("left", -STRAFE_DELTA), ("right", STRAFE_DELTA)]),
        ),
        // G_AddViewPitch: positive looks up.
        B::LookUpDownDelta => (
            delta_axis(LOOK, [B::LookUp, B::LookDown]),
            graded(&[("up", LOOK_DELTA_DEGREES), ("down", -LOOK_DELTA_DEGREES)]),
        ),
        B::MoveUpDownDelta => (
            delta_axis(FLY, [B::MoveUp, B::MoveDown]),
            graded(&[("up", FLY_DELTA), ("down", -FLY_DELTA)]),
        ),
        other => match select_weapon_slot(other) {
            Some(slot) => (WEAPON.into(), press(&slot_choice(slot))),
            None => {
                // STRAFE (the strafe-modifier key) must not take the strafe axis's name.
                let name = match other {
                    B::Strafe => "strafe_key".to_string(),
                    _ => other.name().to_ascii_lowercase(),
                };
                (name.clone(), press(&name))
            }
        },
    }
}

/// The slot a SELECT_WEAPONn button selects (SELECT_WEAPON0 is slot 0).
fn select_weapon_slot(button: Button) -> Option<usize> {
    button
        .name()
        .strip_prefix("SELECT_WEAPON")
        .and_then(|digit| digit.parse().ok())
}

/// The highest allowed logit's index (first on ties); 0, the no-op, when nothing is allowed.
/// `logits` and `mask` are one sub-space's slices.
pub fn masked_argmax(logits: &[f32], mask: &[bool]) -> usize {
    assert_eq!(logits.len(), mask.len(), "one mask entry per logit");
    let mut best: Option<(usize, f32)> = None;
    for (i, (&logit, &allowed)) in logits.iter().zip(mask).enumerate() {
        let better = match best {
            None => true,
            Some((_, top)) => logit > top,
        };
        if allowed && better {
            best = Some((i, logit));
        }
    }
    best.map_or(0, |(i, _)| i)
}

/// Samples from the softmax of the allowed logits with a caller-drawn `uniform` in [0, 1):
/// the choice whose cumulative probability first exceeds it. 0 when nothing is allowed.
pub fn masked_sample(logits: &[f32], mask: &[bool], uniform: f32) -> usize {
    let best = masked_argmax(logits, mask);
    if !mask.iter().any(|&m| m) {
        return best;
    }
    // Shift by the largest allowed logit so exp cannot overflow.
    let top = logits[best];
    let allowed = || {
        logits
            .iter()
            .zip(mask)
            .enumerate()
            .filter(|(_, (_, &m))| m)
            .map(move |(i, (&l, _))| (i, (l - top).exp()))
    };
    let total: f32 = allowed().map(|(_, w)| w).sum();
    let mut left = uniform.clamp(0.0, 1.0) * total;
    let mut last = best;
    for (i, weight) in allowed() {
        if left < weight {
            return i;
        }
        left -= weight;
        last = i;
    }
    // Rounding can leave a sliver past the end: it belongs to the last allowed choice.
    last
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mirror_swaps_left_and_right_and_keeps_the_rest() {
        let space = ActionSpace::deathmatch();
        let mirror = space.mirror_choices();
        for (s, sub) in space.sub_spaces.iter().enumerate() {
            let names: Vec<&str> = mirror[s]
                .iter()
                .map(|&c| sub.choices[c].name.as_str())
                .collect();
            let expected: Vec<&str> = match sub.name.as_str() {
                STRAFE => vec![NONE, "right", "left"],
                TURN => vec![NONE, "right_fast", "right_slow", "left_slow", "left_fast"],
                _ => sub.choices.iter().map(|c| c.name.as_str()).collect(),
            };
            assert_eq!(names, expected, "sub-space {}", sub.name);
            // Mirroring twice is the identity.
            for c in 0..sub.choices.len() {
                assert_eq!(mirror[s][mirror[s][c]], c);
            }
        }
        // A left turn mirrored turns as far the other way.
        let turn = space
            .sub_spaces
            .iter()
            .position(|s| s.name == TURN)
            .unwrap();
        let degrees = |c: usize| {
            let mut joint = vec![0; space.sub_spaces.len()];
            joint[turn] = c;
            space.turn_degrees(&space.decode(&joint).unwrap())
        };
        for (c, &m) in mirror[turn].iter().enumerate() {
            assert_eq!(degrees(m), -degrees(c));
        }
    }

    #[test]
    fn deathmatch_space_has_the_documented_layout() {
        let space = ActionSpace::deathmatch();
        space.validate().unwrap();
        let names: Vec<&str> = space.sub_spaces.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, [MOVE, STRAFE, TURN, ATTACK, TOOL, WEAPON]);
        assert_eq!(space.total(), 24);
        assert_eq!(space.offsets(), [0, 3, 6, 11, 13, 16]);
        assert_eq!(
            space.buttons(),
            [
                Button::MoveForward,
                Button::MoveBackward,
                Button::MoveLeft,
                Button::MoveRight,
                Button::TurnLeftRightDelta,
                Button::Attack,
                Button::Use,
                Button::ActivateSelectedItem,
                Button::SelectWeapon1,
                Button::SelectWeapon2,
                Button::SelectWeapon3,
                Button::SelectWeapon4,
                Button::SelectWeapon5,
                Button::SelectWeapon6,
                Button::SelectWeapon7,
            ]
        );
        let weapon = &space.sub_spaces[5];
        assert_eq!(weapon.choice_index(KEEP), Some(0));
        assert_eq!(weapon.choice_index("slot7"), Some(7));
        assert_eq!(choice_slot("slot7"), Some(7));
        assert_eq!(choice_slot(KEEP), None);
    }

    #[test]
    fn decode_maps_picks_to_button_values() {
        let space = ActionSpace::deathmatch();
        // backward, strafe right, turn left slow, fire, no tool, select slot 3.
        let action = space.decode(&[2, 2, 2, 1, 0, 3]).unwrap();
        let mut expected = vec![0.0; 15];
        expected[1] = 1.0; // MOVE_BACKWARD
        expected[3] = 1.0; // MOVE_RIGHT
        expected[4] = -TURN_SLOW_DEGREES; // TURN_LEFT_RIGHT_DELTA, negative is left
        expected[5] = 1.0; // ATTACK
        expected[10] = 1.0; // SELECT_WEAPON3
        assert_eq!(action, expected);
        assert_eq!(space.turn_degrees(&action), -TURN_SLOW_DEGREES);
        let mut finer = action.clone();
        assert!(space.set_turn(&mut finer, -0.4));
        assert_eq!(space.turn_degrees(&finer), -0.4);
        assert_eq!(finer[5], 1.0, "the other buttons stay");
        assert_eq!(space.decode(&[0; 6]).unwrap(), vec![0.0; 15]);
        assert!(matches!(
            space.decode(&[0; 5]),
            Err(Error::JointArity {
                expected: 6,
                actual: 5
            })
        ));
        assert!(matches!(
            space.decode(&[0, 0, 5, 0, 0, 0]),
            Err(Error::ChoiceOutOfRange {
                index: 5,
                len: 5,
                ..
            })
        ));
    }

    #[test]
    fn shared_buttons_combine_as_documented() {
        let space = ActionSpace {
            sub_spaces: vec![
                SubSpace::new(
                    "a",
                    vec![
                        Choice::noop(NONE),
                        Choice::new(
                            "both",
                            &[(Button::Attack, 1.0), (Button::TurnLeftRightDelta, 2.0)],
                        ),
                    ],
                ),
                SubSpace::new(
                    "b",
                    vec![
                        Choice::noop(NONE),
                        Choice::new(
                            "both",
                            &[(Button::Attack, 1.0), (Button::TurnLeftRightDelta, 3.0)],
                        ),
                    ],
                ),
            ],
        };
        space.validate().unwrap();
        assert_eq!(
            space.buttons(),
            [Button::Attack, Button::TurnLeftRightDelta]
        );
        assert_eq!(space.decode(&[1, 1]).unwrap(), [1.0, 5.0]);
    }

    #[test]
    fn validate_refuses_malformed_spaces() {
        let good = ActionSpace::deathmatch();
        let mut no_subs = good.clone();
        no_subs.sub_spaces.clear();
        assert!(matches!(no_subs.validate(), Err(Error::NoSubSpaces)));

        let mut empty = good.clone();
        empty.sub_spaces[1].choices.clear();
        assert!(matches!(empty.validate(), Err(Error::EmptySubSpace(n)) if n == STRAFE));

        let mut twin = good.clone();
        twin.sub_spaces[1].name = MOVE.to_string();
        assert!(matches!(
            twin.validate(),
            Err(Error::DuplicateName {
                what: "sub-space",
                ..
            })
        ));

        let mut twin_choice = good.clone();
        twin_choice.sub_spaces[0].choices[2].name = FORWARD.to_string();
        assert!(matches!(
            twin_choice.validate(),
            Err(Error::DuplicateName { what: "choice", .. })
        ));

        let mut pressing_first = good.clone();
        pressing_first.sub_spaces[3].choices.swap(0, 1);
        assert!(matches!(
            pressing_first.validate(),
            Err(Error::FirstChoiceNotNoop { .. })
        ));

        let mut bad_value = good;
        bad_value.sub_spaces[2].choices[1].presses[0].1 = f64::NAN;
        assert!(matches!(bad_value.validate(), Err(Error::BadPress { .. })));
    }

    #[test]
    fn basic_scenario_buttons_group_into_exclusive_sub_spaces() {
        let space =
            ActionSpace::for_buttons(&[Button::MoveLeft, Button::MoveRight, Button::Attack])
                .unwrap();
        let layout: Vec<(&str, Vec<&str>)> = space
            .sub_spaces
            .iter()
            .map(|s| {
                (
                    s.name.as_str(),
                    s.choices.iter().map(|c| c.name.as_str()).collect(),
                )
            })
            .collect();
        assert_eq!(
            layout,
            [
                (STRAFE, vec![NONE, "left", "right"]),
                (ATTACK, vec![NONE, FIRE])
            ]
        );
        assert_eq!(
            space.buttons(),
            [Button::MoveLeft, Button::MoveRight, Button::Attack]
        );
        let mut buttons = space.decode(&[1, 1]).unwrap();
        assert_eq!(buttons, [1.0, 0.0, 1.0]);
        assert!(!space.set_turn(&mut buttons, 2.0), "no turn button to set");
        assert_eq!(buttons, [1.0, 0.0, 1.0]);
    }

    #[test]
    fn for_buttons_keeps_scenario_order_and_separates_clashing_axes() {
        let space = ActionSpace::for_buttons(&[
            Button::Attack,
            Button::TurnLeft,
            Button::MoveForward,
            Button::TurnRight,
            Button::TurnLeftRightDelta,
            Button::SelectWeapon2,
            Button::Jump,
            Button::Strafe,
            Button::SelectWeapon5,
        ])
        .unwrap();
        let names: Vec<&str> = space.sub_spaces.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(
            names,
            [
                ATTACK,
                TURN,
                MOVE,
                "turn_delta",
                WEAPON,
                "jump",
                "strafe_key"
            ]
        );
        assert_eq!(space.sub_spaces[1].choices.len(), 3);
        assert_eq!(space.sub_spaces[3].choices.len(), 5);
        let weapon: Vec<&str> = space.sub_spaces[4]
            .choices
            .iter()
            .map(|c| c.name.as_str())
            .collect();
        assert_eq!(weapon, [KEEP, "slot2", "slot5"]);
        // Buttons follow sub-space order, not the scenario's: set the game's available
        // buttons from `buttons()` so decoded vectors line up.
        assert_eq!(
            space.buttons(),
            [
                Button::Attack,
                Button::TurnLeft,
                Button::TurnRight,
                Button::MoveForward,
                Button::TurnLeftRightDelta,
                Button::SelectWeapon2,
                Button::SelectWeapon5,
                Button::Jump,
                Button::Strafe,
            ]
        );

        let delta_only = ActionSpace::for_buttons(&[Button::MoveForwardBackwardDelta]).unwrap();
        assert_eq!(delta_only.sub_spaces[0].name, MOVE);
        assert_eq!(delta_only.decode(&[2]).unwrap(), [-MOVE_DELTA]);

        assert!(matches!(
            ActionSpace::for_buttons(&[]),
            Err(Error::NoButtons)
        ));
        assert!(matches!(
            ActionSpace::for_buttons(&[Button::Use, Button::Use]),
            Err(Error::DuplicateButton(_))
        ));
    }

    #[test]
    fn card_json_round_trips_by_button_name() {
        let space = ActionSpace::deathmatch();
        let json = serde_json::to_string(&space).unwrap();
        assert!(json.contains(r#"["TURN_LEFT_RIGHT_DELTA",-7.5]"#));
        let back: ActionSpace = serde_json::from_str(&json).unwrap();
        assert_eq!(back, space);
        let bad = json.replace("MOVE_FORWARD", "MOVE_SIDEWAYS");
        assert!(serde_json::from_str::<ActionSpace>(&bad).is_err());
    }

    #[test]
    fn argmax_skips_masked_choices() {
        assert_eq!(masked_argmax(&[1.0, 5.0, 3.0], &[true, false, true]), 2);
        assert_eq!(masked_argmax(&[1.0, 5.0, 5.0], &[true, true, true]), 1);
        assert_eq!(masked_argmax(&[1.0, 5.0], &[false, false]), 0);
    }

    #[test]
    fn sampling_follows_the_masked_softmax() {
        // Allowed logits ln 1, ln 3 (index 1 masked): probabilities 1/4 and 3/4.
        let logits = [0.0, 10.0, 3f32.ln()];
        let mask = [true, false, true];
        assert_eq!(masked_sample(&logits, &mask, 0.0), 0);
        assert_eq!(masked_sample(&logits, &mask, 0.24), 0);
        assert_eq!(masked_sample(&logits, &mask, 0.26), 2);
        assert_eq!(masked_sample(&logits, &mask, 0.999_999), 2);
        assert_eq!(masked_sample(&logits, &[false; 3], 0.5), 0);
    }

    #[test]
    fn joint_helpers_work_per_sub_space_slice() {
        let space =
            ActionSpace::for_buttons(&[Button::MoveLeft, Button::MoveRight, Button::Attack])
                .unwrap();
        let logits = [0.0, 2.0, 1.0, 5.0, 0.0];
        let mask = [true, false, true, true, false];
        assert_eq!(space.greedy(&logits, &mask).unwrap(), [2, 0]);
        assert_eq!(space.sample(&logits, &mask, &[0.0, 0.9]).unwrap(), [0, 0]);
        assert!(space.greedy(&logits[1..], &mask[1..]).is_err());
        assert!(space.sample(&logits, &mask, &[0.5]).is_err());
    }
}
