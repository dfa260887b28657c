//! Reading a dataset back: `info.json`, the task and episode tables, and episodes as
//! RecordBatches (one episode in memory at a time, read by its row groups) or in batches of a
//! few row groups' rows ([`Dataset::episode_batches`]). The episodes table
//! is every `meta/episodes/chunk-*/file-*.parquet` in (chunk, file) order, as LeRobot splits it
//! by size; each episode's data file is the one its row names.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{AsArray, RecordBatch};
use arrow::datatypes::{Int64Type, Schema, SchemaRef};
use parquet::arrow::arrow_reader::{RowSelection, RowSelector};

use super::error::{DatasetError, Result};
use super::frames::{EpisodeRecord, column, decode_ingest_batch};
use super::layout::{CANOPY_META_PATH, EPISODES_DIR, FileId, INFO_PATH, STATS_PATH, TASKS_PATH};
use super::meta::{CanopyMeta, Info};
use super::pq;
use super::schema::COL_EPISODE_INDEX;
use super::tables::{EpisodeMeta, read_episodes, read_tasks};

/// An open dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    root: PathBuf,
    info: Info,
    tasks: Vec<String>,
    episodes: Vec<EpisodeMeta>,
    /// The episodes table's files, in order.
    episodes_files: Vec<PathBuf>,
    canopy: Option<CanopyMeta>,
}

impl Dataset {
    /// Opens the dataset at `root` and checks that its tables agree with `info.json`.
    pub fn open(root: &Path) -> Result<Dataset> {
        let info_path = root.join(INFO_PATH);
        if !info_path.is_file() {
            return Err(DatasetError::NotADataset {
                path: root.to_path_buf(),
                reason: format!(
                    "no {INFO_PATH} (never finalized, or a finalize was interrupted: run it again)"
                ),
            });
        }
        let info = Info::load(&info_path)?;
        let tasks = read_tasks(&root.join(TASKS_PATH))?;
        let mut episodes = Vec::new();
        let mut episodes_files = Vec::new();
        for (id, path) in episodes_files_of(root)? {
            episodes.extend(read_episodes(&path, id)?);
            episodes_files.push(path);
        }
        let canopy_path = root.join(CANOPY_META_PATH);
        let canopy = if canopy_path.is_file() {
            Some(CanopyMeta::load(&canopy_path)?)
        } else {
            None
        };
        let ds = Dataset {
            root: root.to_path_buf(),
            info,
            tasks,
            episodes,
            episodes_files,
            canopy,
        };
        ds.check()?;
        Ok(ds)
    }

    fn check(&self) -> Result<()> {
        let bad = |reason: String| DatasetError::NotADataset {
            path: self.root.clone(),
            reason,
        };
        if self.info.total_episodes != self.episodes.len() as u64 {
            return Err(bad(format!(
                "info.json says {} episodes, the episodes table has {}",
                self.info.total_episodes,
                self.episodes.len()
            )));
        }
        if self.info.total_tasks != self.tasks.len() as u64 {
            return Err(bad(format!(
                "info.json says {} tasks, the tasks table has {}",
                self.info.total_tasks,
                self.tasks.len()
            )));
        }
        let mut next = 0u64;
        for (i, e) in self.episodes.iter().enumerate() {
            if e.episode_index != i as u64 || e.dataset_from_index != next {
                return Err(bad(format!(
                    "episodes table row {i}: episode {} from {}, expected episode {i} from {next}",
                    e.episode_index, e.dataset_from_index
                )));
            }
            next = e.dataset_to_index;
        }
        if self.info.total_frames != next {
            return Err(bad(format!(
                "info.json says {} frames, the episodes sum to {next}",
                self.info.total_frames
            )));
        }
        Ok(())
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn info(&self) -> &Info {
        &self.info
    }

    pub fn tasks(&self) -> &[String] {
        &self.tasks
    }

    pub fn episodes(&self) -> &[EpisodeMeta] {
        &self.episodes
    }

    /// The episodes table's files (`meta/episodes/chunk-CCC/file-FFF.parquet`), in order.
    pub fn episodes_files(&self) -> &[PathBuf] {
        &self.episodes_files
    }

    /// `meta/canopy.json` when present (datasets canopy wrote).
    pub fn canopy(&self) -> Option<&CanopyMeta> {
        self.canopy.as_ref()
    }

    /// `meta/stats.json` as JSON.
    pub fn stats_json(&self) -> Result<serde_json::Value> {
        let p = self.root.join(STATS_PATH);
        let text = std::fs::read_to_string(&p).map_err(|e| DatasetError::io(&p, e))?;
        serde_json::from_str(&text).map_err(|e| DatasetError::json(&p, e))
    }

    /// The path of a data file, from `info.json`'s `data_path` template.
    pub fn data_file_path(&self, id: FileId) -> Result<PathBuf> {
        Ok(self.root.join(format_template(&self.info.data_path, id)?))
    }

    /// Every data file, in order.
    pub fn data_files(&self) -> Result<Vec<PathBuf>> {
        let mut ids: Vec<FileId> = self.episodes.iter().map(|e| e.data_file).collect();
        ids.dedup();
        ids.into_iter().map(|id| self.data_file_path(id)).collect()
    }

    /// The data files' Arrow schema (read from the first file, without file metadata).
    pub fn schema(&self) -> Result<SchemaRef> {
        let first = self
            .episodes
            .first()
            .ok_or_else(|| DatasetError::NotADataset {
                path: self.root.clone(),
                reason: "no episodes".into(),
            })?;
        let (_, schema) = pq::read_metadata(&self.data_file_path(first.data_file)?)?;
        Ok(Arc::new(Schema::new(schema.fields().clone())))
    }

    /// One episode's rows.
    pub fn read_episode(&self, episode: usize) -> Result<RecordBatch> {
        let len = self.episode_meta(episode)?.length;
        let rows = usize::try_from(len).unwrap_or(usize::MAX).max(1);
        let batches = self
            .episode_batches(episode, rows)?
            .collect::<Result<Vec<_>>>()?;
        let schema = match batches.first() {
            Some(b) => b.schema(),
            None => self.schema()?,
        };
        arrow::compute::concat_batches(&schema, &batches)
            .map_err(|e| DatasetError::arrow(self.root.display().to_string(), e))
    }

    fn episode_meta(&self, episode: usize) -> Result<&EpisodeMeta> {
        self.episodes
            .get(episode)
            .ok_or(DatasetError::EpisodeOutOfRange {
                episode,
                total: self.episodes.len(),
            })
    }

    /// One episode's rows in batches of at most `rows` rows, each read when it is needed
    /// (issue 12 item 5: an hour-long episode is never held whole).
    pub fn episode_batches(
        &self,
        episode: usize,
        rows: usize,
    ) -> Result<impl Iterator<Item = Result<RecordBatch>> + use<>> {
        let ep = self.episode_meta(episode)?;
        let path = self.data_file_path(ep.data_file)?;
        let ctx = path.display().to_string();
        // Row offset of the episode inside its file: episodes fill files in order.
        let file_start = self
            .episodes
            .iter()
            .find(|e| e.data_file == ep.data_file)
            .map(|e| e.dataset_from_index)
            .unwrap_or(ep.dataset_from_index);
        let start = ep.dataset_from_index.saturating_sub(file_start);
        let end = start.saturating_add(ep.length);
        let b = pq::open(&path)?;
        let mut groups = Vec::new();
        let mut first_row: Option<u64> = None;
        let mut at = 0u64;
        for (g, rg) in b.metadata().row_groups().iter().enumerate() {
            let n = u64::try_from(rg.num_rows()).unwrap_or(0);
            if at < end && at + n > start {
                groups.push(g);
                first_row.get_or_insert(at);
            }
            at += n;
        }
        let first_row = first_row.ok_or_else(|| {
            DatasetError::schema(
                &ctx,
                format!("no rows {start}..{end} for episode {episode}"),
            )
        })?;
        if end > at {
            return Err(DatasetError::schema(
                &ctx,
                format!("episode {episode} runs past the file's rows"),
            ));
        }
        let skip = usize::try_from(start - first_row).unwrap_or(usize::MAX);
        let len = usize::try_from(ep.length).unwrap_or(usize::MAX);
        let selection = RowSelection::from(vec![RowSelector::skip(skip), RowSelector::select(len)]);
        let reader = b
            .with_row_groups(groups)
            .with_row_selection(selection)
            .with_batch_size(rows.max(1))
            .build()
            .map_err(|e| DatasetError::parquet(&path, e))?;
        Ok(reader.map(move |batch| {
            let batch = batch.map_err(|e| DatasetError::arrow(&ctx, e))?;
            let batch = RecordBatch::try_new(
                Arc::new(Schema::new(batch.schema().fields().clone())),
                batch.columns().to_vec(),
            )
            .map_err(|e| DatasetError::arrow(&ctx, e))?;
            let eps = column(&batch, COL_EPISODE_INDEX, &ctx)?
                .as_primitive_opt::<Int64Type>()
                .ok_or_else(|| DatasetError::column(&ctx, COL_EPISODE_INDEX, "not int64"))?;
            if eps.iter().any(|v| v != Some(episode as i64)) {
                return Err(DatasetError::column(
                    &ctx,
                    COL_EPISODE_INDEX,
                    format!("rows of episode {episode} hold other episode numbers"),
                ));
            }
            Ok(batch)
        }))
    }

    /// Streams every episode in order.
    pub fn iter_episodes(&self) -> impl Iterator<Item = Result<(&EpisodeMeta, RecordBatch)>> + '_ {
        self.episodes
            .iter()
            .enumerate()
            .map(|(i, e)| self.read_episode(i).map(|b| (e, b)))
    }

    /// One episode of an ingest dataset as frame records (ticks from `timestamp` x `fps`).
    pub fn read_ingest_episode(&self, episode: usize) -> Result<EpisodeRecord> {
        let batch = self.read_episode(episode)?;
        let ep = self
            .episodes
            .get(episode)
            .ok_or(DatasetError::EpisodeOutOfRange {
                episode,
                total: self.episodes.len(),
            })?;
        Ok(EpisodeRecord {
            task: ep.tasks.first().cloned().unwrap_or_default(),
            source: ep.source.clone(),
            frames: decode_ingest_batch(&batch, self.info.fps)?,
        })
    }
}

/// Every `meta/episodes/chunk-CCC/file-FFF.parquet` under `root`, in (chunk, file) order
/// (numerically: `chunk-1000` after `chunk-999`). Other names (temporary files) are skipped;
/// none at all is an error.
fn episodes_files_of(root: &Path) -> Result<Vec<(FileId, PathBuf)>> {
    let dir = root.join(EPISODES_DIR);
    let entries = |d: &Path| -> Result<Vec<(String, PathBuf, bool)>> {
        let mut v = Vec::new();
        for e in std::fs::read_dir(d).map_err(|e| DatasetError::io(d, e))? {
            let e = e.map_err(|e| DatasetError::io(d, e))?;
            let is_dir = e
                .file_type()
                .map_err(|x| DatasetError::io(e.path(), x))?
                .is_dir();
            v.push((
                e.file_name().to_string_lossy().into_owned(),
                e.path(),
                is_dir,
            ));
        }
        Ok(v)
    };
    let mut files = Vec::new();
    if dir.is_dir() {
        for (chunk, chunk_path, is_dir) in entries(&dir)? {
            if !is_dir {
                continue;
            }
            for (name, path, is_dir) in entries(&chunk_path)? {
                if let Some(id) = FileId::parse(&chunk, &name).filter(|_| !is_dir) {
                    files.push((id, path));
                }
            }
        }
    }
    if files.is_empty() {
        return Err(DatasetError::NotADataset {
            path: root.to_path_buf(),
            reason: format!("no {EPISODES_DIR}/chunk-*/file-*.parquet"),
        });
    }
    files.sort();
    for w in files.windows(2) {
        if let [(a, pa), (b, pb)] = w
            && a == b
        {
            return Err(DatasetError::NotADataset {
                path: root.to_path_buf(),
                reason: format!(
                    "{} and {} are both episodes file chunk {} file {}",
                    pa.display(),
                    pb.display(),
                    a.chunk,
                    a.file
                ),
            });
        }
    }
    Ok(files)
}

/// Fills a LeRobot path template (`{chunk_index:03d}`, `{file_index:03d}`; Python's format
/// syntax for integers with an optional zero-padded width).
pub fn format_template(template: &str, id: FileId) -> Result<String> {
    let bad = |why: &str| DatasetError::schema("data_path", format!("`{template}`: {why}"));
    let mut out = String::new();
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(rest.get(..open).unwrap_or_default());
        let after = rest.get(open + 1..).unwrap_or_default();
        let close = after.find('}').ok_or_else(|| bad("unclosed `{`"))?;
        let field = after.get(..close).unwrap_or_default();
        let (name, spec) = field.split_once(':').unwrap_or((field, ""));
        let value = match name {
            "chunk_index" => id.chunk,
            "file_index" => id.file,
            other => return Err(bad(&format!("unknown field `{other}`"))),
        };
        let width = match spec {
            "" | "d" => 0,
            s => s
                .strip_prefix('0')
                .and_then(|w| w.strip_suffix('d'))
                .and_then(|w| w.parse::<usize>().ok())
                .ok_or_else(|| bad(&format!("format `{s}`")))?,
        };
        out.push_str(&format!("{value:0width$}"));
        rest = after.get(close + 1..).unwrap_or_default();
    }
    out.push_str(rest);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::layout::DATA_PATH_TEMPLATE;

    #[test]
    fn template_formats_like_python() {
        let id = FileId { chunk: 3, file: 12 };
        assert_eq!(
            format_template(DATA_PATH_TEMPLATE, id).unwrap(),
            "data/chunk-003/file-012.parquet"
        );
        assert_eq!(
            PathBuf::from(format_template(DATA_PATH_TEMPLATE, id).unwrap()),
            id.data_path()
        );
        assert_eq!(
            format_template("x/{file_index}-{chunk_index:05d}", id).unwrap(),
            "x/12-00003"
        );
        assert!(format_template("{episode_index:03d}", id).is_err());
        assert!(format_template("{chunk_index", id).is_err());
    }
}
