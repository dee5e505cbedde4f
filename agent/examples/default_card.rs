//! Prints the model card of a deathmatch policy trained at 160x120 RGB24, frame skip 4.
use d2ah_agent::actions::ActionSpace;
use d2ah_agent::contract::{ModelCard, ScreenSource, TrainingRun};

fn main() {
    let card = ModelCard::new(
        ActionSpace::deathmatch(),
        ScreenSource {
            width: 160,
            height: 120,
            format: "RGB24".into(),
            rows: None,
            fine: None,
            weapon: true,
        },
        4,
        TrainingRun {
            command: "d2ah-train init".into(),
            frames: 0,
            seed: 0,
            maps: vec![],
            commit: String::new(),
            created: String::new(),
        },
    );
    println!("{}", card.to_json().expect("card serialises"));
}
