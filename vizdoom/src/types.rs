//! Engine enums, in the exact order of ViZDoom 1.3.2's `ViZDoomTypes.h`: the discriminant
//! is what crosses the C shim, the name is what `.cfg` files and error messages use.

/// Declares a C-compatible enum whose variants carry the engine's own upper-case name.
macro_rules! engine_enum {
    ($(#[$m:meta])* $name:ident { $($variant:ident = $text:literal,)* }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        #[repr(i32)]
        pub enum $name { $($variant,)* }

        impl $name {
            /// Every variant, in engine order.
            pub const ALL: &'static [$name] = &[$($name::$variant,)*];

            /// The engine's name, as written in `.cfg` files (e.g. `MOVE_FORWARD`).
            pub fn name(self) -> &'static str {
                match self { $($name::$variant => $text,)* }
            }

            /// Parses an engine name, case-insensitively.
            pub fn from_name(text: &str) -> Option<$name> {
                let upper = text.trim().to_ascii_uppercase();
                Self::ALL.iter().copied().find(|v| v.name() == upper)
            }

            /// The engine's integer value of this variant.
            pub fn raw(self) -> i32 {
                self as i32
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

engine_enum! {
    /// A player input. The last five are delta buttons that take a signed amount.
    Button {
        Attack = "ATTACK",
        Use = "USE",
        Jump = "JUMP",
        Crouch = "CROUCH",
        Turn180 = "TURN180",
        Altattack = "ALTATTACK",
        Reload = "RELOAD",
        Zoom = "ZOOM",
        Speed = "SPEED",
        Strafe = "STRAFE",
        MoveRight = "MOVE_RIGHT",
        MoveLeft = "MOVE_LEFT",
        MoveBackward = "MOVE_BACKWARD",
        MoveForward = "MOVE_FORWARD",
        TurnRight = "TURN_RIGHT",
        TurnLeft = "TURN_LEFT",
        LookUp = "LOOK_UP",
        LookDown = "LOOK_DOWN",
        MoveUp = "MOVE_UP",
        MoveDown = "MOVE_DOWN",
        Land = "LAND",
        SelectWeapon1 = "SELECT_WEAPON1",
        SelectWeapon2 = "SELECT_WEAPON2",
        SelectWeapon3 = "SELECT_WEAPON3",
        SelectWeapon4 = "SELECT_WEAPON4",
        SelectWeapon5 = "SELECT_WEAPON5",
        SelectWeapon6 = "SELECT_WEAPON6",
        SelectWeapon7 = "SELECT_WEAPON7",
        SelectWeapon8 = "SELECT_WEAPON8",
        SelectWeapon9 = "SELECT_WEAPON9",
        SelectWeapon0 = "SELECT_WEAPON0",
        SelectNextWeapon = "SELECT_NEXT_WEAPON",
        SelectPrevWeapon = "SELECT_PREV_WEAPON",
        DropSelectedWeapon = "DROP_SELECTED_WEAPON",
        ActivateSelectedItem = "ACTIVATE_SELECTED_ITEM",
        SelectNextItem = "SELECT_NEXT_ITEM",
        SelectPrevItem = "SELECT_PREV_ITEM",
        DropSelectedItem = "DROP_SELECTED_ITEM",
        LookUpDownDelta = "LOOK_UP_DOWN_DELTA",
        TurnLeftRightDelta = "TURN_LEFT_RIGHT_DELTA",
        MoveForwardBackwardDelta = "MOVE_FORWARD_BACKWARD_DELTA",
        MoveLeftRightDelta = "MOVE_LEFT_RIGHT_DELTA",
        MoveUpDownDelta = "MOVE_UP_DOWN_DELTA",
    }
}

engine_enum! {
    /// A game variable readable from the state (health, ammo, frags, position...).
    GameVariable {
        Killcount = "KILLCOUNT",
        Itemcount = "ITEMCOUNT",
        Secretcount = "SECRETCOUNT",
        Fragcount = "FRAGCOUNT",
        Deathcount = "DEATHCOUNT",
        Hitcount = "HITCOUNT",
        HitsTaken = "HITS_TAKEN",
        Damagecount = "DAMAGECOUNT",
        DamageTaken = "DAMAGE_TAKEN",
        Health = "HEALTH",
        Armor = "ARMOR",
        Dead = "DEAD",
        OnGround = "ON_GROUND",
        AttackReady = "ATTACK_READY",
        AltattackReady = "ALTATTACK_READY",
        SelectedWeapon = "SELECTED_WEAPON",
        SelectedWeaponAmmo = "SELECTED_WEAPON_AMMO",
        Ammo0 = "AMMO0",
        Ammo1 = "AMMO1",
        Ammo2 = "AMMO2",
        Ammo3 = "AMMO3",
        Ammo4 = "AMMO4",
        Ammo5 = "AMMO5",
        Ammo6 = "AMMO6",
        Ammo7 = "AMMO7",
        Ammo8 = "AMMO8",
        Ammo9 = "AMMO9",
        Weapon0 = "WEAPON0",
        Weapon1 = "WEAPON1",
        Weapon2 = "WEAPON2",
        Weapon3 = "WEAPON3",
        Weapon4 = "WEAPON4",
        Weapon5 = "WEAPON5",
        Weapon6 = "WEAPON6",
        Weapon7 = "WEAPON7",
        Weapon8 = "WEAPON8",
        Weapon9 = "WEAPON9",
        PositionX = "POSITION_X",
        PositionY = "POSITION_Y",
        PositionZ = "POSITION_Z",
        Angle = "ANGLE",
        Pitch = "PITCH",
        Roll = "ROLL",
        ViewHeight = "VIEW_HEIGHT",
        VelocityX = "VELOCITY_X",
        VelocityY = "VELOCITY_Y",
        VelocityZ = "VELOCITY_Z",
        CameraPositionX = "CAMERA_POSITION_X",
        CameraPositionY = "CAMERA_POSITION_Y",
        CameraPositionZ = "CAMERA_POSITION_Z",
        CameraAngle = "CAMERA_ANGLE",
        CameraPitch = "CAMERA_PITCH",
        CameraRoll = "CAMERA_ROLL",
        CameraFov = "CAMERA_FOV",
        PlayerNumber = "PLAYER_NUMBER",
        PlayerCount = "PLAYER_COUNT",
        Player1Fragcount = "PLAYER1_FRAGCOUNT",
        Player2Fragcount = "PLAYER2_FRAGCOUNT",
        Player3Fragcount = "PLAYER3_FRAGCOUNT",
        Player4Fragcount = "PLAYER4_FRAGCOUNT",
        Player5Fragcount = "PLAYER5_FRAGCOUNT",
        Player6Fragcount = "PLAYER6_FRAGCOUNT",
        Player7Fragcount = "PLAYER7_FRAGCOUNT",
        Player8Fragcount = "PLAYER8_FRAGCOUNT",
        Player9Fragcount = "PLAYER9_FRAGCOUNT",
        Player10Fragcount = "PLAYER10_FRAGCOUNT",
        Player11Fragcount = "PLAYER11_FRAGCOUNT",
        Player12Fragcount = "PLAYER12_FRAGCOUNT",
        Player13Fragcount = "PLAYER13_FRAGCOUNT",
        Player14Fragcount = "PLAYER14_FRAGCOUNT",
        Player15Fragcount = "PLAYER15_FRAGCOUNT",
        Player16Fragcount = "PLAYER16_FRAGCOUNT",
        User1 = "USER1",
        User2 = "USER2",
        User3 = "USER3",
        User4 = "USER4",
        User5 = "USER5",
        User6 = "USER6",
        User7 = "USER7",
        User8 = "USER8",
        User9 = "USER9",
        User10 = "USER10",
        User11 = "USER11",
        User12 = "USER12",
        User13 = "USER13",
        User14 = "USER14",
        User15 = "USER15",
        User16 = "USER16",
        User17 = "USER17",
        User18 = "USER18",
        User19 = "USER19",
        User20 = "USER20",
        User21 = "USER21",
        User22 = "USER22",
        User23 = "USER23",
        User24 = "USER24",
        User25 = "USER25",
        User26 = "USER26",
        User27 = "USER27",
        User28 = "USER28",
        User29 = "USER29",
        User30 = "USER30",
        User31 = "USER31",
        User32 = "USER32",
        User33 = "USER33",
        User34 = "USER34",
        User35 = "USER35",
        User36 = "USER36",
        User37 = "USER37",
        User38 = "USER38",
        User39 = "USER39",
        User40 = "USER40",
        User41 = "USER41",
        User42 = "USER42",
        User43 = "USER43",
        User44 = "USER44",
        User45 = "USER45",
        User46 = "USER46",
        User47 = "USER47",
        User48 = "USER48",
        User49 = "USER49",
        User50 = "USER50",
        User51 = "USER51",
        User52 = "USER52",
        User53 = "USER53",
        User54 = "USER54",
        User55 = "USER55",
        User56 = "USER56",
        User57 = "USER57",
        User58 = "USER58",
        User59 = "USER59",
        User60 = "USER60",
    }
}

engine_enum! {
    /// A screen resolution supported by the engine.
    ScreenResolution {
        Res160x120 = "RES_160X120",
        Res200x125 = "RES_200X125",
        Res200x150 = "RES_200X150",
        Res256x144 = "RES_256X144",
        Res256x160 = "RES_256X160",
        Res256x192 = "RES_256X192",
        Res320x180 = "RES_320X180",
        Res320x200 = "RES_320X200",
        Res320x240 = "RES_320X240",
        Res320x256 = "RES_320X256",
        Res400x225 = "RES_400X225",
        Res400x250 = "RES_400X250",
        Res400x300 = "RES_400X300",
        Res512x288 = "RES_512X288",
        Res512x320 = "RES_512X320",
        Res512x384 = "RES_512X384",
        Res640x360 = "RES_640X360",
        Res640x400 = "RES_640X400",
        Res640x480 = "RES_640X480",
        Res800x450 = "RES_800X450",
        Res800x500 = "RES_800X500",
        Res800x600 = "RES_800X600",
        Res1024x576 = "RES_1024X576",
        Res1024x640 = "RES_1024X640",
        Res1024x768 = "RES_1024X768",
        Res1280x720 = "RES_1280X720",
        Res1280x800 = "RES_1280X800",
        Res1280x960 = "RES_1280X960",
        Res1280x1024 = "RES_1280X1024",
        Res1400x787 = "RES_1400X787",
        Res1400x875 = "RES_1400X875",
        Res1400x1050 = "RES_1400X1050",
        Res1600x900 = "RES_1600X900",
        Res1600x1000 = "RES_1600X1000",
        Res1600x1200 = "RES_1600X1200",
        Res1920x1080 = "RES_1920X1080",
    }
}

engine_enum! {
    /// Layout of the screen buffer.
    ScreenFormat {
        Crcgcb = "CRCGCB",
        Rgb24 = "RGB24",
        Rgba32 = "RGBA32",
        Argb32 = "ARGB32",
        Cbcgcr = "CBCGCR",
        Bgr24 = "BGR24",
        Bgra32 = "BGRA32",
        Abgr32 = "ABGR32",
        Gray8 = "GRAY8",
        Doom256Colors8 = "DOOM_256_COLORS8",
    }
}

engine_enum! {
    /// Synchronous or asynchronous, player or spectator.
    Mode {
        Player = "PLAYER",
        Spectator = "SPECTATOR",
        AsyncPlayer = "ASYNC_PLAYER",
        AsyncSpectator = "ASYNC_SPECTATOR",
    }
}

engine_enum! {
    /// What the automap buffer shows.
    AutomapMode {
        Normal = "NORMAL",
        Whole = "WHOLE",
        Objects = "OBJECTS",
        ObjectsWithSize = "OBJECTS_WITH_SIZE",
    }
}

impl Button {
    /// Delta buttons take a signed amount (e.g. degrees to turn) instead of 0/1.
    pub fn is_delta(self) -> bool {
        self.raw() >= Button::LookUpDownDelta.raw()
    }
}

impl ScreenResolution {
    /// Width and height in pixels, read from the name (`RES_320X240` is 320x240).
    pub fn size(self) -> (u32, u32) {
        let dims = &self.name()[4..];
        let (w, h) = dims.split_once('X').expect("resolution names are RES_WxH");
        (w.parse().expect("width"), h.parse().expect("height"))
    }

    /// The resolution of the given size, if the engine has one.
    pub fn from_size(width: u32, height: u32) -> Option<ScreenResolution> {
        Self::ALL
            .iter()
            .copied()
            .find(|r| r.size() == (width, height))
    }
}

impl ScreenFormat {
    /// Bytes per pixel in the screen buffer.
    pub fn channels(self) -> usize {
        match self {
            ScreenFormat::Gray8 | ScreenFormat::Doom256Colors8 => 1,
            ScreenFormat::Rgb24
            | ScreenFormat::Bgr24
            | ScreenFormat::Crcgcb
            | ScreenFormat::Cbcgcr => 3,
            _ => 4,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_order_matches_the_engine() {
        assert_eq!(Button::Attack.raw(), 0);
        assert_eq!(Button::MoveForward.raw(), 13);
        assert_eq!(Button::MoveUpDownDelta.raw(), 42);
        assert_eq!(Button::ALL.len(), 43);
        assert_eq!(GameVariable::Health.raw(), 9);
        assert_eq!(
            GameVariable::from_name("selected_weapon_ammo"),
            Some(GameVariable::SelectedWeaponAmmo)
        );
        assert_eq!(Button::from_name("JUMPY"), None);
        for b in Button::ALL {
            assert_eq!(Button::from_name(b.name()), Some(*b));
        }
    }

    #[test]
    fn resolution_sizes() {
        assert_eq!(ScreenResolution::Res320x240.size(), (320, 240));
        assert_eq!(
            ScreenResolution::from_size(160, 120),
            Some(ScreenResolution::Res160x120)
        );
        assert!(Button::TurnLeftRightDelta.is_delta());
        assert!(!Button::DropSelectedItem.is_delta());
    }
}
