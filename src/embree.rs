//! Embree 3 binding (in progress)
