//! The bag's message stream: the files one after the other, each streamed by its storage.
//!
//! A broken message is one `Err` item: a message whose zstd data does not decompress or whose
//! topic id is unknown is skipped with an error and the stream goes on; a storage read error
//! ends that file (the next `next` moves on to the following file).

use super::mcap_storage::McapStream;
use super::sqlite::{SqliteItem, SqliteStream, StreamItem};
use super::{Bag, BagError, MessageAt, OpenedFile, RawMessage, Storage, compression};
use std::collections::BTreeSet;

enum Current {
    Sqlite(SqliteStream),
    Mcap(Box<McapStream>),
}

/// Iterator over a bag's messages; see [`Bag::messages`].
pub struct Messages<'a> {
    bag: &'a Bag,
    filter: Option<BTreeSet<usize>>,
    next_file: usize,
    current: Option<(usize, Current)>,
    index: u64,
}

impl<'a> Messages<'a> {
    pub(crate) fn new(bag: &'a Bag, filter: Option<BTreeSet<usize>>) -> Self {
        Messages {
            bag,
            filter,
            next_file: 0,
            current: None,
            index: 0,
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
                Ok(Current::Sqlite(db.stream(file.zstd, ids)))
            }
            Storage::Mcap(m) => Ok(Current::Mcap(Box::new(m.stream()?))),
        }
    }
}

impl Iterator for Messages<'_> {
    type Item = Result<RawMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        let bag: &Bag = self.bag;
        let topic_name = |t: usize| bag.topics.get(t).map(|t| t.name.clone());
        loop {
            if self.current.is_none() {
                let fi = self.next_file;
                let file = self.bag.opened.get(fi)?;
                self.next_file += 1;
                match self.open_file(file) {
                    Ok(c) => self.current = Some((fi, c)),
                    Err(e) => return Some(Err(e)),
                }
            }
            let (fi, current) = self.current.as_mut()?;
            let fi = *fi;
            let file = bag.opened.get(fi)?;
            let path = bag
                .files
                .get(fi)
                .map(|f| f.path.clone())
                .unwrap_or_default();
            match current {
                Current::Sqlite(s) => match s.next_item() {
                    None => self.current = None,
                    Some(StreamItem::WorkerLost(reason)) => {
                        self.current = None;
                        return Some(Err(BagError::Corrupt {
                            path,
                            at: MessageAt {
                                index: self.index,
                                topic: None,
                            },
                            reason,
                        }));
                    }
                    Some(StreamItem::Item(SqliteItem::Failed(source))) => {
                        self.current = None;
                        return Some(Err(BagError::SqliteRead {
                            path,
                            at: MessageAt {
                                index: self.index,
                                topic: None,
                            },
                            source,
                        }));
                    }
                    Some(StreamItem::Item(SqliteItem::Row {
                        topic_id,
                        timestamp,
                        data,
                    })) => {
                        let index = self.index;
                        self.index += 1;
                        let Some(&topic) = file.topic_map.get(&topic_id) else {
                            return Some(Err(BagError::Corrupt {
                                path,
                                at: MessageAt { index, topic: None },
                                reason: format!("topic id {topic_id} is not in the topics table"),
                            }));
                        };
                        return Some(match data {
                            Ok(data) => Ok(RawMessage {
                                topic,
                                log_time_ns: timestamp,
                                publish_time_ns: None,
                                data,
                                file: fi,
                                index,
                            }),
                            Err(source) => Err(BagError::Decompress {
                                path,
                                at: MessageAt {
                                    index,
                                    topic: topic_name(topic),
                                },
                                source,
                            }),
                        });
                    }
                },
                Current::Mcap(s) => match s.next_item() {
                    None => self.current = None,
                    Some(Err(source)) => {
                        self.current = None;
                        return Some(Err(BagError::Mcap {
                            path,
                            at: Some(MessageAt {
                                index: self.index,
                                topic: None,
                            }),
                            source,
                        }));
                    }
                    Some(Ok(item)) => {
                        let topic = file.topic_map.get(&i64::from(item.channel.id)).copied();
                        // Filtered-out messages are not part of this stream: no index.
                        if let (Some(t), Some(f)) = (topic, self.filter.as_ref())
                            && !f.contains(&t)
                        {
                            continue;
                        }
                        let index = self.index;
                        self.index += 1;
                        let at = MessageAt {
                            index,
                            topic: Some(item.channel.topic.clone()),
                        };
                        let Some(topic) = topic else {
                            return Some(Err(BagError::Corrupt {
                                path,
                                at,
                                reason: format!(
                                    "channel {} is not in the file's summary",
                                    item.channel.id
                                ),
                            }));
                        };
                        let times = (
                            i64::try_from(item.log_time),
                            i64::try_from(item.publish_time),
                        );
                        let (Ok(log_time_ns), Ok(publish_time_ns)) = times else {
                            return Some(Err(BagError::Corrupt {
                                path,
                                at,
                                reason: format!(
                                    "time beyond i64 ns (log {}, publish {})",
                                    item.log_time, item.publish_time
                                ),
                            }));
                        };
                        let data = if file.zstd.applies(&item.data) {
                            match compression::decompress_message(&item.data) {
                                Ok(d) => d,
                                Err(source) => {
                                    return Some(Err(BagError::Decompress { path, at, source }));
                                }
                            }
                        } else {
                            item.data
                        };
                        return Some(Ok(RawMessage {
                            topic,
                            log_time_ns,
                            publish_time_ns: Some(publish_time_ns),
                            data,
                            file: fi,
                            index,
                        }));
                    }
                },
            }
        }
    }
}
