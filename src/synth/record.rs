//! Writes messages into a sink while keeping the per-topic manifest (counts and hashes) that
//! independent readers check the bag against, and the generator's values of every message
//! (noted by the generator from its own inputs, not read back from the serialized bytes).

use std::collections::BTreeMap;

use serde::Serialize;
use sha2::{Digest, Sha256};

use super::SynthError;
use crate::bag::BagWriter;
use crate::hex;
use crate::msg::RosMessage;

/// Per-topic record of what was written.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct TopicManifest {
    #[serde(rename = "type")]
    pub type_name: String,
    pub count: u64,
    /// SHA-256 of the concatenated serialized (CDR) messages in log order.
    pub cdr_sha256: String,
    /// For image topics: SHA-256 of the concatenated `data` fields.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub data_sha256: Option<String>,
}

/// What one recording holds.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Manifest {
    pub topics: BTreeMap<String, TopicManifest>,
    /// The SE(2) the episode's task layout was moved by (`canopy-synth --layout seen|novel`);
    /// absent for the fixed layout.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub layout_shift: Option<super::episode::LayoutShift>,
    /// Per topic, in write order, the values the generator put into each message (see
    /// [`Recorder::note`]); `canopy-synth --values-out` writes them, `manifest.json` does not.
    #[serde(skip)]
    pub values: BTreeMap<String, Vec<serde_json::Value>>,
}

struct TopicLog {
    id: usize,
    type_name: String,
    count: u64,
    cdr: Sha256,
    data: Option<Sha256>,
}

/// A sink plus the manifest of everything written through it.
pub struct Recorder<'s> {
    sink: &'s mut dyn BagWriter,
    logs: BTreeMap<String, TopicLog>,
    values: BTreeMap<String, Vec<serde_json::Value>>,
}

impl<'s> Recorder<'s> {
    pub fn new(sink: &'s mut dyn BagWriter) -> Self {
        Recorder {
            sink,
            logs: BTreeMap::new(),
            values: BTreeMap::new(),
        }
    }

    /// Notes the generator's values of the message just written on `topic` (from the
    /// generator's inputs: the scripted pose, the rendered pixels, ...), for readers to compare
    /// with what they decode.
    pub fn note(&mut self, topic: &str, value: serde_json::Value) {
        self.values
            .entry(topic.to_string())
            .or_default()
            .push(value);
    }

    /// Registers `name` with message type `M`; `image` topics also hash their pixel bytes.
    pub fn add_topic<'a, M: RosMessage<'a>>(
        &mut self,
        name: &str,
        image: bool,
    ) -> Result<(), SynthError> {
        let id = self.sink.add_topic(name, M::TYPE_NAME, M::DEFINITION)?;
        self.logs.insert(
            name.to_string(),
            TopicLog {
                id,
                type_name: M::TYPE_NAME.to_string(),
                count: 0,
                cdr: Sha256::new(),
                data: image.then(Sha256::new),
            },
        );
        Ok(())
    }

    /// Serializes (little-endian CDR) and writes `msg` on `topic`; `pixels` are the image
    /// payload of an image topic.
    pub fn write<'a, M: RosMessage<'a>>(
        &mut self,
        topic: &str,
        log_ns: i64,
        msg: &M,
        pixels: Option<&[u8]>,
    ) -> Result<(), SynthError> {
        let log = self
            .logs
            .get_mut(topic)
            .ok_or_else(|| SynthError::Recorder(format!("topic {topic} was not added")))?;
        let bytes = msg.encode(false);
        self.sink.write(log.id, log_ns, &bytes)?;
        log.count += 1;
        log.cdr.update(&bytes);
        if let (Some(h), Some(p)) = (log.data.as_mut(), pixels) {
            h.update(p);
        }
        Ok(())
    }

    pub fn finish(self) -> Manifest {
        Manifest {
            topics: self
                .logs
                .into_iter()
                .map(|(name, log)| {
                    let m = TopicManifest {
                        type_name: log.type_name,
                        count: log.count,
                        cdr_sha256: hex::encode(&log.cdr.finalize()),
                        data_sha256: log.data.map(|h| hex::encode(&h.finalize())),
                    };
                    (name, m)
                })
                .collect(),
            layout_shift: None,
            values: self.values,
        }
    }
}
