//! Shared D2AH agent logic: no ML framework, no engine handle; plain data in, plain data out.
#![forbid(unsafe_code)]
pub mod actions;
pub mod contract;
pub mod masks;
pub mod obs;
pub mod options;
pub mod perception;
pub mod rewards;
pub mod rng;
pub mod scripted;

/// Everything that can go wrong in this crate: malformed buffers, action spaces or model cards.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{what}: expected {expected} values, got {actual}")]
    BufferSize {
        what: &'static str,
        expected: usize,
        actual: usize,
    },
    #[error("screen format {0} is not supported (use RGB24, BGR24 or GRAY8)")]
    UnsupportedFormat(String),
    #[error("screen size {width}x{height} is empty")]
    EmptyScreen { width: usize, height: usize },
    #[error("the view's rows {top}..{bottom} lie outside a {height}-row buffer")]
    BandOutside {
        top: usize,
        bottom: usize,
        height: usize,
    },
    #[error("screen width {width} is wider than the {max} pixels preprocessing takes")]
    ScreenTooWide { width: usize, max: usize },
    #[error("the action space has no sub-spaces")]
    NoSubSpaces,
    #[error("sub-space `{0}` has no choices")]
    EmptySubSpace(String),
    #[error("duplicate {what} name `{name}`")]
    DuplicateName { what: &'static str, name: String },
    #[error("sub-space `{sub_space}`: its first choice `{choice}` must press nothing, so masks always have a no-op to leave")]
    FirstChoiceNotNoop { sub_space: String, choice: String },
    #[error("sub-space `{sub_space}`, choice `{choice}`: press value {value} of {button} must be finite and non-zero")]
    BadPress {
        sub_space: String,
        choice: String,
        button: String,
        value: f64,
    },
    #[error("no factorized action space can be built from an empty button list")]
    NoButtons,
    #[error("button {0} appears twice in the button list")]
    DuplicateButton(String),
    #[error("joint action has {actual} parts, the action space has {expected} sub-spaces")]
    JointArity { expected: usize, actual: usize },
    #[error("sub-space `{sub_space}` has {len} choices, index {index} is out of range")]
    ChoiceOutOfRange {
        sub_space: String,
        index: usize,
        len: usize,
    },
    #[error("model card contract version {found}, this build speaks {expected}")]
    ContractVersion { found: u32, expected: u32 },
    #[error("model input `{0}` is not allowed: the bot plays from the screen and HUD only")]
    ForbiddenInput(String),
    #[error("model card: {0}")]
    BadCard(String),
    #[error("model card JSON: {0}")]
    Json(#[from] serde_json::Error),
}

pub type Result<T> = std::result::Result<T, Error>;
