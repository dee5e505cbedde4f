//! Plays one episode of the basic scenario with random buttons and prints its return.
use vizdoom::{Game, ScreenFormat, ScreenResolution};

fn main() -> vizdoom::Result<()> {
    let mut game = Game::new()?;
    game.load_scenario("basic")?;
    game.set_screen_resolution(ScreenResolution::Res160x120)?;
    game.set_screen_format(ScreenFormat::Gray8)?;
    game.init()?;
    let buttons = game.available_buttons()?;
    println!("buttons: {buttons:?}, engine pid {:?}", game.engine_pid());
    game.new_episode()?;
    let mut steps = 0u64;
    while !game.is_episode_finished()? {
        let mut action = vec![0.0; buttons.len()];
        action[(steps as usize) % buttons.len()] = 1.0;
        game.make_action(&action, 4)?;
        steps += 1;
    }
    println!(
        "episode over after {steps} steps, return {:.1}",
        game.total_reward()?
    );
    Ok(())
}
