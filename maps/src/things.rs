//! Doom 2 thing types (plus ZDoom's stealth monsters, which Oblige can place),
//! grouped by what the deathmatch pass does with them.

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Category {
    PlayerStart,
    DeathmatchStart,
    Weapon,
    Ammo,
    Health,
    Armor,
    Powerup,
    Key,
    Monster,
    Teleport,
    /// Decorations and anything unknown; may be solid.
    Other,
}

pub const PLAYER1_START: u16 = 1;
pub const DEATHMATCH_START: u16 = 11;

const TYPES: &[(u16, &str, Category)] = {
    use Category::*;
    &[
        (1, "Player 1 start", PlayerStart),
        (2, "Player 2 start", PlayerStart),
        (3, "Player 3 start", PlayerStart),
        (4, "Player 4 start", PlayerStart),
        (11, "Deathmatch start", DeathmatchStart),
        (14, "Teleport destination", Teleport),
        (2005, "Chainsaw", Weapon),
        (2001, "Shotgun", Weapon),
        (82, "Super shotgun", Weapon),
        (2002, "Chaingun", Weapon),
        (2003, "Rocket launcher", Weapon),
        (2004, "Plasma rifle", Weapon),
        (2006, "BFG9000", Weapon),
        (2007, "Clip", Ammo),
        (2048, "Box of bullets", Ammo),
        (2008, "Shells", Ammo),
        (2049, "Box of shells", Ammo),
        (2010, "Rocket", Ammo),
        (2046, "Box of rockets", Ammo),
        (2047, "Energy cell", Ammo),
        (17, "Energy cell pack", Ammo),
        (8, "Backpack", Ammo),
        (2011, "Stimpack", Health),
        (2012, "Medikit", Health),
        (2014, "Health bonus", Health),
        (2013, "Soulsphere", Health),
        (83, "Megasphere", Health),
        (2015, "Armor bonus", Armor),
        (2018, "Green armor", Armor),
        (2019, "Blue armor", Armor),
        (2022, "Invulnerability", Powerup),
        (2023, "Berserk", Powerup),
        (2024, "Partial invisibility", Powerup),
        (2025, "Radiation suit", Powerup),
        (2026, "Computer area map", Powerup),
        (2045, "Light amplification visor", Powerup),
        (5, "Blue keycard", Key),
        (6, "Yellow keycard", Key),
        (13, "Red keycard", Key),
        (38, "Red skull key", Key),
        (39, "Yellow skull key", Key),
        (40, "Blue skull key", Key),
        (3004, "Zombieman", Monster),
        (9, "Shotgun guy", Monster),
        (65, "Heavy weapon dude", Monster),
        (3001, "Imp", Monster),
        (3002, "Demon", Monster),
        (58, "Spectre", Monster),
        (3006, "Lost soul", Monster),
        (3005, "Cacodemon", Monster),
        (69, "Hell knight", Monster),
        (3003, "Baron of Hell", Monster),
        (68, "Arachnotron", Monster),
        (71, "Pain elemental", Monster),
        (66, "Revenant", Monster),
        (67, "Mancubus", Monster),
        (64, "Arch-vile", Monster),
        (7, "Spider Mastermind", Monster),
        (16, "Cyberdemon", Monster),
        (84, "Wolfenstein SS", Monster),
        (72, "Commander Keen", Monster),
        (88, "Icon of Sin", Monster),
        (89, "Monster spawner", Monster),
        (87, "Spawn spot", Monster),
        (9050, "Stealth arachnotron", Monster),
        (9051, "Stealth arch-vile", Monster),
        (9052, "Stealth Baron of Hell", Monster),
        (9053, "Stealth cacodemon", Monster),
        (9054, "Stealth heavy weapon dude", Monster),
        (9055, "Stealth demon", Monster),
        (9056, "Stealth hell knight", Monster),
        (9057, "Stealth imp", Monster),
        (9058, "Stealth mancubus", Monster),
        (9059, "Stealth revenant", Monster),
        (9060, "Stealth shotgun guy", Monster),
        (9061, "Stealth zombieman", Monster),
        (2035, "Barrel", Other),
    ]
};

pub fn category(kind: u16) -> Category {
    TYPES
        .iter()
        .find(|t| t.0 == kind)
        .map_or(Category::Other, |t| t.2)
}

pub fn name(kind: u16) -> Option<&'static str> {
    TYPES.iter().find(|t| t.0 == kind).map(|t| t.1)
}

pub fn is_monster(kind: u16) -> bool {
    category(kind) == Category::Monster
}

pub fn is_pickup(kind: u16) -> bool {
    use Category::*;
    matches!(category(kind), Weapon | Ammo | Health | Armor | Powerup)
}

/// Things a player picks up or spawns at: safe, walkable spots.
pub fn is_open_spot(kind: u16) -> bool {
    use Category::*;
    is_pickup(kind) || matches!(category(kind), PlayerStart | DeathmatchStart)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn types_are_unique_and_classified() {
        for (i, a) in TYPES.iter().enumerate() {
            assert!(
                TYPES[i + 1..].iter().all(|b| b.0 != a.0),
                "type {} listed twice",
                a.0
            );
        }
        assert!(is_monster(3001) && is_monster(9057) && is_monster(16));
        assert!(!is_monster(1) && !is_monster(2001) && !is_monster(2035));
        assert!(is_pickup(2019) && !is_pickup(1) && !is_pickup(5));
        assert!(
            is_open_spot(2012) && is_open_spot(11) && !is_open_spot(2035) && !is_open_spot(3001)
        );
        assert_eq!(category(12345), Category::Other);
        assert_eq!(name(82), Some("Super shotgun"));
    }
}
