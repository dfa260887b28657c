//! The dataset layer: LeRobot v3.0 datasets on disk, knowing nothing of bags or burn.
//!
//! A stage turns each input into one episode RecordBatch in its schema (ingest: [`frames`]
//! from [`FrameRecord`]s; canon: the ingest columns plus its own) and writes it as a *part*
//! ([`part`]) in the dataset's [`cache`] (outside the dataset), named by the input's and the
//! config's hashes so a re-run skips it. [`finalize`] numbers the parts' episodes by input path
//! and writes `data/`, `meta/info.json`, `meta/stats.json`, `meta/tasks.parquet` and the
//! episodes table. [`reader`] opens the result.
//! Every file is written under a temporary name and renamed when complete ([`atomic`]).

pub mod atomic;
pub mod cache;
pub mod error;
pub mod fault;
pub mod finalize;
pub mod frames;
pub mod layout;
pub mod lock;
pub mod meta;
pub mod ordered;
pub mod part;
pub mod pq;
pub mod provenance;
pub mod rank;
pub mod reader;
pub mod schema;
pub mod shards;
pub mod stats;
pub mod tables;

pub use cache::{Cache, PruneSummary};
pub use error::{DatasetError, Result};
pub use finalize::{FinalizeOptions, FinalizeSummary, PartSelection, finalize, plan_files};
pub use frames::{EpisodeRecord, FrameRecord, decode_ingest_batch, ingest_batch, ingest_rows};
pub use layout::FileId;
pub use meta::{CanopyMeta, FeatureInfo, Info};
pub use part::{
    IngestPartWriter, PartInfo, PartKey, PartWriter, part_exists, read_part_info, rows_per_group,
    write_ingest_part, write_part,
};
pub use provenance::{Provenance, SourceInfo, config_hash, sha256_path, size_of_path};
pub use reader::Dataset;
pub use schema::{ActionKind, IngestShape, SchemaDoc, ingest_schema};
pub use stats::{DatasetStats, EpisodeStats, FeatureStats};
pub use tables::EpisodeMeta;
