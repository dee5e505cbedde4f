//! `d2ah-train demonstrator`: the scripted demonstrator as a player that joins a host, so
//! that `d2ah-bot match --agent` scores the teacher of every imitation round under the
//! match's own conditions (the host's length, its 10-second respawn delay, the held-out
//! maps) in the same Table I as the bot. Only the trainer can field it: it sees through the
//! depth and labels buffers, which the bot never turns on.
use crate::demos::{explored, perceived_with, Percept};
use crate::envs::{enable_privileged, positions, seen_objects, variables, POSITION};
use anyhow::{Context, Result};
use d2ah_agent::actions::ActionSpace;
use d2ah_agent::contract::{InputSpec, ScreenView};
use d2ah_agent::masks::{action_mask, MaskInfo};
use d2ah_agent::obs::{Hud, ScreenReader, HUD_VARIABLES, SCREEN_LEN};
use d2ah_agent::options::label_option;
use d2ah_agent::perception::{perceive, Frame};
use d2ah_agent::rng::SplitMix64;
use d2ah_agent::scripted::{scripted_action, Route};
use d2ah_bot::brain::{Brain, Sampling};
use d2ah_bot::player::{join_host, play_out, Controller, Length, Score};
use d2ah_bot::setup::{pixel_game, MapRef, Timing};
use d2ah_bot::BotError;
use std::time::Duration;
use vizdoom::multiplayer::JoinSettings;

/// Where and how the demonstrator plays.
#[derive(Debug, Clone)]
pub struct DemonstratorConfig {
    pub join: JoinSettings,
    /// The host's WAD and level, which the joining player must load.
    pub map: MapRef,
    pub timing: Timing,
    /// The engine's always-run (`cl_run`), as the built-in bots move; every recording walked.
    pub run: bool,
    pub route: Route,
    /// Chance per sub-space of a random allowed choice, as `demos --explore` (0: the
    /// demonstrator's own choices throughout).
    pub explore: f32,
    /// Seeds the Navigator's random turns and the exploration.
    pub seed: u64,
    pub join_timeout_s: u64,
    pub step_timeout_s: u64,
    /// A probe of what a student's perception costs in a match: an exported policy whose
    /// pixel reading of these `percepts` the demonstrator acts on instead of its labels
    /// (`demos --student-perception`, with the student never driving).
    pub student: Option<std::path::PathBuf>,
    pub percepts: Vec<Percept>,
    /// A probe of what the small enemies are worth: enemies covering fewer source pixels
    /// than this are not seen (0: every enemy the labels count, from `min_enemy_pixels`).
    pub min_enemy_pixels: usize,
}

/// A student's pixel reading of each screen, as the bot reads it with its card's play.
struct StudentSight {
    brain: Brain,
    /// Its `screen` input from the engine's, as its card's band says.
    reader: ScreenReader,
    screen: Vec<f32>,
    percepts: Vec<Percept>,
}

/// The demonstrator as a [`Controller`]: privileged perception of each state, the labeller's
/// worker, that worker's masks and scripted choices.
struct Demonstrator {
    space: ActionSpace,
    hud_at: Vec<usize>,
    position_at: Vec<usize>,
    /// The engine's screen, width and height, that the labels are of.
    source: (usize, usize),
    route: Route,
    explore: f32,
    rng: SplitMix64,
    student: Option<StudentSight>,
    min_enemy_pixels: usize,
}

impl Controller for Demonstrator {
    fn act(&mut self, state: &vizdoom::State) -> d2ah_bot::Result<Vec<f64>> {
        let vars = state.game_variables;
        let pick = |at: &[usize]| -> Vec<f64> { at.iter().map(|&i| vars[i]).collect() };
        let hud = Hud::from_values(&pick(&self.hud_at))?;
        let (Some(depth), Some(labels)) = (state.depth, state.labels_buffer) else {
            return Err(BotError::Engine(vizdoom::Error::Engine(
                "the state has no depth or labels buffer, which the demonstrator sees by".into(),
            )));
        };
        let objects = seen_objects(&state.labels);
        let own = pick(&self.position_at);
        let (width, height) = self.source;
        let mut frame = perceive(&Frame {
            width,
            height,
            depth,
            labels,
            objects: &objects,
            player_id: None,
            own_position: Some([own[0], own[1], own[2]]),
        })?;
        frame.enemies.retain(|e| e.pixels >= self.min_enemy_pixels);
        if let Some(sight) = &mut self.student {
            // The student reads no fine screen (checked in `play`).
            sight
                .reader
                .read(state.screen, &mut sight.screen, &mut [])?;
            let decision = sight
                .brain
                .decide(&sight.screen, &[], &hud.features(), hud)?;
            frame = perceived_with(frame, &decision.seen, &sight.percepts);
        }
        let worker = label_option(&frame, &hud);
        let allowed = action_mask(&self.space, worker, &MaskInfo::privileged(&frame, hud));
        let expert = scripted_action(
            &self.space,
            worker,
            &frame,
            &hud,
            self.rng.unit(),
            self.route,
        );
        let executed = explored(&self.space, &expert, &allowed, self.explore, &mut self.rng);
        let buttons = self.space.decode(&executed)?;
        if let Some(sight) = &mut self.student {
            sight.brain.drove_instead(&buttons);
        }
        Ok(buttons)
    }

    fn reset(&mut self) {
        if let Some(sight) = &mut self.student {
            sight.brain.reset();
        }
    }
}

/// Whether a student that `sees` can read the screens of the demonstrator's `engine`: any
/// band of them at its frame skip; not a fine screen, which would need the engine to render
/// finer than the labels the demonstrator sees by.
fn fits_the_demonstrator(sees: &InputSpec, engine: &InputSpec) -> Result<()> {
    let shows = ScreenView {
        rows: sees.screen_source.rows,
        weapon: sees.screen_source.weapon,
        ..engine.screen_source.screen_view()
    };
    anyhow::ensure!(
        shows.feeds(&sees.screen_source.screen_view())
            && sees.screen_source.format == engine.screen_source.format
            && sees.frame_skip == engine.frame_skip,
        "it sees {} at frame skip {}; the demonstrator plays the whole {}x{} screen at frame \
         skip {} (a band of it will do, a fine screen will not)",
        sees.screen_source.screen_view(),
        sees.frame_skip,
        engine.screen_source.width,
        engine.screen_source.height,
        engine.frame_skip
    );
    Ok(())
}

/// Joins the host, plays the match to its end and scores it, as `d2ah-bot play --join`.
pub fn play(config: &DemonstratorConfig) -> Result<Score> {
    anyhow::ensure!(
        (0.0..=1.0).contains(&config.explore),
        "--explore must lie in [0, 1], got {}",
        config.explore
    );
    anyhow::ensure!(
        config.percepts.is_empty() || config.student.is_some(),
        "--student-perception needs a --student whose heads to see with"
    );
    let space = ActionSpace::deathmatch();
    // The card the demonstrations are recorded with: their screen, buttons and frame skip.
    let mut card = crate::train::model_card(space.clone(), Vec::new(), config.seed, "", 0);
    let student = match &config.student {
        Some(path) => {
            let policy = d2ah_bot::policy::Policy::load(path)?;
            fits_the_demonstrator(&policy.card().inputs, &card.inputs)
                .with_context(|| format!("student {}", path.display()))?;
            // The weapon is drawn as the student saw it; the demonstrator reads no pixels.
            card.inputs.screen_source.weapon = policy.card().inputs.screen_source.weapon;
            // Its frame skip is its card's, which the check above makes the demonstrator's.
            Some(Brain::new(policy, Sampling::Greedy, true))
        }
        None => None,
    };
    let mut game = pixel_game(&card, None, config.timing, config.run)?;
    game.set_available_game_variables(&variables())?;
    enable_privileged(&mut game)?;
    let step = Duration::from_secs(config.step_timeout_s);
    join_host(
        &mut game,
        &config.join,
        &config.map,
        config.join_timeout_s,
        step,
    )?;
    // The host decides: with viz_nocheat it turns the buffers off for every player.
    let (depth, labels, _) = game.privileged_buffers()?;
    if !(depth && labels) {
        game.close()?;
        anyhow::bail!(
            "the host at {}:{} forbids the depth and labels buffers the demonstrator sees by \
             (viz_nocheat); host with `d2ah-bot host --allow-privileged` or `d2ah-bot match \
             --allow-privileged`",
            config.join.host,
            config.join.port
        );
    }
    let (width, height, _) = game.screen_shape()?;
    let format = game.screen_format()?;
    let mut demonstrator = Demonstrator {
        space,
        hud_at: positions(&HUD_VARIABLES),
        position_at: positions(&POSITION),
        source: (width, height),
        route: config.route,
        explore: config.explore,
        rng: SplitMix64::new(config.seed ^ 0xd3e0),
        student: student.map(|brain| StudentSight {
            reader: ScreenReader::new(&brain.policy().card().inputs.screen_source, format),
            brain,
            screen: vec![0f32; SCREEN_LEN],
            percepts: config.percepts.clone(),
        }),
        min_enemy_pixels: config.min_enemy_pixels,
    };
    let score = play_out(
        &mut game,
        &mut demonstrator,
        &config.join.name,
        Length::Match,
        card.inputs.frame_skip,
    )
    .with_context(|| format!("playing as {}", config.join.name))?;
    game.close()?;
    Ok(score)
}

#[cfg(test)]
mod tests {
    use super::*;
    use d2ah_agent::contract::FineScreen;

    #[test]
    fn a_student_of_any_band_or_weapon_fits_one_of_a_fine_screen_or_other_skip_does_not() {
        let card = crate::train::model_card(ActionSpace::deathmatch(), Vec::new(), 1, "", 0);
        let engine = card.inputs.clone();
        assert!(fits_the_demonstrator(&engine, &engine).is_ok());
        let mut band = engine.clone();
        band.screen_source.rows = Some([24, 96]);
        assert!(fits_the_demonstrator(&band, &engine).is_ok());
        // One that saw no weapon drawn too: the demonstrator's engine then draws none.
        let mut bare = band.clone();
        bare.screen_source.weapon = false;
        assert!(fits_the_demonstrator(&bare, &engine).is_ok());
        let mut fine = band.clone();
        fine.screen_source.fine = Some(FineScreen {
            scale: 2,
            rows: [38, 82],
        });
        let refused = fits_the_demonstrator(&fine, &engine)
            .unwrap_err()
            .to_string();
        assert!(refused.contains("fine rows 38:82"), "{refused}");
        let mut skip = engine.clone();
        skip.frame_skip += 1;
        assert!(fits_the_demonstrator(&skip, &engine).is_err());
        let mut wide = engine.clone();
        wide.screen_source.width = 320;
        wide.screen_source.height = 240;
        assert!(fits_the_demonstrator(&wide, &engine).is_err());
    }
}
