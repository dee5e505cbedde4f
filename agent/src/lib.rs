//! Shared D2AH agent logic.
