//! `renderloc synth`: a procedural, seeded cross-view town dataset with ground truth.
//!
//! A town (terrain, roads, plaza, buildings with non-repeating facades, trees, street objects)
//! is generated twice: DETAIL (full geometry, sharp textures; renders the queries) and MAP
//! (imitating an aerial photogrammetry model). Phone and UAV queries, day and night, are
//! rendered from DETAIL with simple lighting and sensor effects; GT poses and noisy priors are
//! written in the layout the localizer reads (see [`dataset`]).

pub mod buildings;
pub mod dataset;
pub mod facade;
pub mod geom;
pub mod noise;
pub mod props;
pub mod queries;
pub mod rng;
pub mod terrain;
pub mod textures;
pub mod town;

pub use dataset::{generate_dataset, SynthOptions, SynthStats};
pub use queries::PriorNoise;
pub use town::{generate as generate_town, Town, TownSize};
