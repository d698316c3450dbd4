//! The whatisthis blackboard.
