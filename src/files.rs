//! Pose files and intrinsics lists (in progress)
