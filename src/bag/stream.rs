//! The bag's message stream: the files one after the other, each streamed by its storage.
//!
//! A broken message is one `Err` item: a message whose zstd data does not decompress or whose
//! topic id is unknown is skipped with an error and the stream goes on; a storage read error
//! ends that file (the next `next` moves on to the following file).
//!
//! Every delivered message carries its index among its topic's messages (0-based, bag order):
//! the "message K of topic T" of every error text (see [`super::MessageAt`]). Filtering does not
//! change it, since a topic is either read whole or not at all.

use super::mcap_storage::{McapItem, McapItems, McapStreamError};
use super::sqlite::{SqliteItem, SqliteStream, StreamItem, ZstdMode};
use super::{Bag, BagError, MessageAt, OpenedFile, RawMessage, Storage, compression};
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::Arc;

/// How much of one message a selective stream reads ([`Bag::messages_selected`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Keep {
    /// All of it.
    Whole,
    /// At least its first [`HEAD_BYTES`] bytes (all of it when shorter, or when the file's
    /// messages are zstd-compressed one by one): enough for a `std_msgs/Header` at the start.
    Head,
    /// None of it: the message is counted in its topic, not read and not yielded.
    Nothing,
}

impl Keep {
    /// What can be read of a message in a file whose messages are compressed as `zstd` says:
    /// a head of a message zstd-compressed by metadata is no header, so it is read whole.
    pub(crate) fn in_file(self, zstd: ZstdMode) -> Keep {
        match self {
            Keep::Head if zstd == ZstdMode::Always => Keep::Whole,
            k => k,
        }
    }
}

/// Bytes a [`Keep::Head`] read takes: a Header is 12 bytes plus its frame id.
pub const HEAD_BYTES: usize = 4096;

/// Decides per message, from its bag topic (index into [`Bag::topics`]) and its index among
/// that topic's messages. Runs on the storage's reader thread (sqlite3), hence `Send + Sync`.
pub type Selector = Arc<dyn Fn(usize, u64) -> Keep + Send + Sync>;

enum Current {
    Sqlite(SqliteStream),
    Mcap(Box<dyn McapItems + Send>),
}

/// Iterator over a bag's messages; see [`Bag::messages`].
pub struct Messages<'a> {
    bag: &'a Bag,
    filter: Option<BTreeSet<usize>>,
    select: Option<Selector>,
    /// Pass over what `select` does not keep, CRCs unchecked, where the storage can.
    skim: bool,
    next_file: usize,
    current: Option<(usize, Current)>,
    /// Messages delivered (or failed) so far: the next one's stream position.
    index: u64,
    /// Per topic of the bag: messages of it seen so far.
    per_topic: Vec<u64>,
    /// Messages read from the current file, filtered-out ones included.
    in_file: u64,
}

/// What one read of the current file gave.
enum Step {
    /// The file has nothing more (or failed: `Some(Err)` is then returned first).
    FileEnded(Option<BagError>),
    /// A message the filter excludes: read on.
    Skip,
    Item(Result<RawMessage, BagError>),
}

impl<'a> Messages<'a> {
    pub(crate) fn new(
        bag: &'a Bag,
        filter: Option<BTreeSet<usize>>,
        select: Option<Selector>,
        skim: bool,
    ) -> Self {
        Messages {
            bag,
            filter,
            select,
            skim,
            next_file: 0,
            current: None,
            index: 0,
            per_topic: vec![0; bag.topics.len()],
            in_file: 0,
        }
    }

    fn open_file(&self, file: &OpenedFile) -> Result<Current, BagError> {
        match &file.storage {
            Storage::Sqlite(db) => {
                let ids = self.filter.as_ref().map(|f| {
                    file.topic_map
                        .iter()
                        .filter(|(_, t)| f.contains(t))
                        .map(|(id, _)| *id)
                        .collect::<Vec<i64>>()
                });
                // The worker decides per row; it numbers each topic's rows on from the
                // counts of the files before this one.
                let plan = self.select.as_ref().map(|select| super::sqlite::RowPlan {
                    select: select.clone(),
                    topics: file.topic_map.clone(),
                    next_index: file
                        .topic_map
                        .iter()
                        .map(|(&id, &t)| (id, self.per_topic.get(t).copied().unwrap_or(0)))
                        .collect::<BTreeMap<i64, u64>>(),
                });
                Ok(Current::Sqlite(db.stream(file.zstd, ids, plan)))
            }
            Storage::Mcap(m) => {
                // Selective reads of a file of uncompressed chunks read it record by record:
                // pass 1 skims, pass 2 reads every byte with its CRCs, each kept message once.
                let direct: Option<Box<dyn McapItems + Send>> = match (&self.select, self.skim) {
                    (_, true) => m.skim()?.map(|s| Box::new(s) as _),
                    (Some(_), false) => m.checked()?.map(|c| Box::new(c) as _),
                    (None, false) => None,
                };
                Ok(Current::Mcap(match direct {
                    Some(direct) => direct,
                    None => Box::new(m.stream()?),
                }))
            }
        }
    }

    /// Takes the next stream position and, for a known topic, its per-topic index.
    fn place(&mut self, topic: Option<usize>) -> (u64, Option<u64>) {
        let read = self.index;
        self.index += 1;
        let in_topic = topic.and_then(|t| self.per_topic.get_mut(t)).map(|c| {
            let i = *c;
            *c += 1;
            i
        });
        (read, in_topic)
    }

    fn topic_name(&self, topic: usize) -> Option<String> {
        self.bag.topics.get(topic).map(|t| t.name.clone())
    }

    /// Where the stream stands when a file fails before a message could be placed.
    fn here(&self) -> MessageAt {
        MessageAt {
            topic: None,
            index: None,
            read: self.index,
        }
    }

    fn step_sqlite(&mut self, fi: usize, item: Option<StreamItem>, path: PathBuf) -> Step {
        match item {
            None => Step::FileEnded(None),
            Some(StreamItem::WorkerLost(reason)) => Step::FileEnded(Some(BagError::Corrupt {
                path,
                at: Box::new(self.here()),
                reason,
            })),
            Some(StreamItem::Item(SqliteItem::Failed(source))) => {
                Step::FileEnded(Some(BagError::SqliteRead {
                    path,
                    at: Box::new(self.here()),
                    source,
                }))
            }
            Some(StreamItem::Item(SqliteItem::Skipped { topic_id })) => {
                let topic = self
                    .bag
                    .opened
                    .get(fi)
                    .and_then(|f| f.topic_map.get(&topic_id).copied());
                self.place(topic);
                Step::Skip
            }
            Some(StreamItem::Item(SqliteItem::Row {
                topic_id,
                timestamp,
                data,
                len,
            })) => {
                let topic = self
                    .bag
                    .opened
                    .get(fi)
                    .and_then(|f| f.topic_map.get(&topic_id).copied());
                let (read, in_topic) = self.place(topic);
                let (Some(topic), Some(topic_index)) = (topic, in_topic) else {
                    return Step::Item(Err(BagError::Corrupt {
                        path,
                        at: Box::new(MessageAt {
                            topic: None,
                            index: None,
                            read,
                        }),
                        reason: format!("topic id {topic_id} is not in the topics table"),
                    }));
                };
                Step::Item(match data {
                    Ok(data) => Ok(RawMessage {
                        topic,
                        log_time_ns: timestamp,
                        publish_time_ns: None,
                        len: len.unwrap_or(data.len()),
                        data,
                        file: fi,
                        index: read,
                        topic_index,
                    }),
                    Err(source) => Err(BagError::Decompress {
                        path,
                        at: Box::new(MessageAt {
                            topic: self.topic_name(topic),
                            index: Some(topic_index),
                            read,
                        }),
                        source,
                    }),
                })
            }
        }
    }

    /// Whether file `fi` is an MCAP file whose open-time scan stopped early and every message
    /// that scan counted has been read.
    fn mcap_scan_ended(&self, fi: usize) -> bool {
        match self.bag.opened.get(fi).map(|f| &f.storage) {
            Some(Storage::Mcap(m)) => m.scan_error.is_some() && self.in_file >= m.message_count(),
            _ => false,
        }
    }

    fn step_mcap(
        &mut self,
        fi: usize,
        item: Option<Result<McapItem, McapStreamError>>,
        path: PathBuf,
    ) -> Step {
        let item = match item {
            None => return Step::FileEnded(None),
            // A file whose scan at open stopped early (truncated: a recorder killed mid-write)
            // ends where the scan did; `bag::open` already warned, naming the file and how many
            // messages are readable (issue 12 item 1).
            Some(Err(_)) if self.mcap_scan_ended(fi) => return Step::FileEnded(None),
            Some(Err(McapStreamError::Mcap(source))) => {
                return Step::FileEnded(Some(BagError::Mcap {
                    path,
                    at: Some(Box::new(self.here())),
                    source,
                }));
            }
            Some(Err(McapStreamError::Record(reason))) => {
                return Step::FileEnded(Some(BagError::Corrupt {
                    path,
                    at: Box::new(self.here()),
                    reason,
                }));
            }
            Some(Ok(item)) => item,
        };
        self.in_file += 1;
        let Some(file) = self.bag.opened.get(fi) else {
            return Step::FileEnded(None);
        };
        let topic = file.topic_map.get(&i64::from(item.channel_id)).copied();
        // Filtered-out messages are not part of this stream: no index.
        if let (Some(t), Some(f)) = (topic, self.filter.as_ref())
            && !f.contains(&t)
        {
            return Step::Skip;
        }
        let zstd = file.zstd;
        let (read, in_topic) = self.place(topic);
        if item.kept == Keep::Nothing {
            return Step::Skip; // counted in its topic, not wanted
        }
        let at = Box::new(MessageAt {
            // The bag's name for the topic; else the channel's, when the file declared it.
            topic: topic
                .and_then(|t| self.topic_name(t))
                .or_else(|| item.topic.as_deref().map(str::to_owned)),
            index: in_topic,
            read,
        });
        let (Some(topic), Some(topic_index)) = (topic, in_topic) else {
            return Step::Item(Err(BagError::Corrupt {
                path,
                at,
                reason: format!("channel {} is not in the file's summary", item.channel_id),
            }));
        };
        let times = (
            i64::try_from(item.log_time),
            i64::try_from(item.publish_time),
        );
        let (Ok(log_time_ns), Ok(publish_time_ns)) = times else {
            return Step::Item(Err(BagError::Corrupt {
                path,
                at,
                reason: format!(
                    "time beyond i64 ns (log {}, publish {})",
                    item.log_time, item.publish_time
                ),
            }));
        };
        let (data, len) = if zstd.applies(&item.data) {
            match compression::decompress_message(&item.data) {
                Ok(d) => {
                    let len = d.len();
                    (d, len)
                }
                Err(source) => return Step::Item(Err(BagError::Decompress { path, at, source })),
            }
        } else {
            (item.data, item.len)
        };
        Step::Item(Ok(RawMessage {
            topic,
            log_time_ns,
            publish_time_ns: Some(publish_time_ns),
            len,
            data,
            file: fi,
            index: read,
            topic_index,
        }))
    }
}

impl Iterator for Messages<'_> {
    type Item = Result<RawMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if self.current.is_none() {
                let fi = self.next_file;
                let file = self.bag.opened.get(fi)?;
                self.next_file += 1;
                self.in_file = 0;
                match self.open_file(file) {
                    Ok(c) => self.current = Some((fi, c)),
                    Err(e) => return Some(Err(e)),
                }
            }
            let (fi, current) = self.current.as_mut()?;
            let fi = *fi;
            let path = self
                .bag
                .files
                .get(fi)
                .map(|f| f.path.clone())
                .unwrap_or_default();
            let step = match current {
                Current::Sqlite(s) => {
                    let item = s.next_item();
                    self.step_sqlite(fi, item, path)
                }
                Current::Mcap(s) => {
                    let file = self.bag.opened.get(fi);
                    // Messages filtered out, or that `select` does not want, are not copied.
                    let mut keep = |channel: u16| {
                        let Some(file) = file else {
                            return Keep::Whole;
                        };
                        let Some(&topic) = file.topic_map.get(&i64::from(channel)) else {
                            return Keep::Whole; // an error item follows
                        };
                        if self.filter.as_ref().is_some_and(|f| !f.contains(&topic)) {
                            return Keep::Nothing;
                        }
                        let index = self.per_topic.get(topic).copied().unwrap_or(0);
                        self.select.as_ref().map_or(Keep::Whole, |select| {
                            select(topic, index).in_file(file.zstd)
                        })
                    };
                    let item = s.next_item(&mut keep);
                    self.step_mcap(fi, item, path)
                }
            };
            match step {
                Step::FileEnded(err) => {
                    self.current = None;
                    if let Some(e) = err {
                        return Some(Err(e));
                    }
                }
                Step::Skip => {}
                Step::Item(item) => return Some(item),
            }
        }
    }
}
