//! Reading a `.rrd` back with Rerun's own decoder, for the tests of what is logged.

use std::collections::BTreeSet;

use re_log_encoding::rrd::DecoderApp;
use re_log_types::LogMsg;

/// The entity paths (without the leading `/`) and timeline names of every chunk of an `.rrd`,
/// and the number of chunks; panics when it does not decode.
pub fn entities_and_timelines(bytes: &[u8]) -> (BTreeSet<String>, BTreeSet<String>, usize) {
    let (mut entities, mut timelines, mut chunks) = (BTreeSet::new(), BTreeSet::new(), 0);
    for msg in DecoderApp::decode_lazy(bytes) {
        if let LogMsg::ArrowMsg(_, arrow) = msg.expect("the .rrd decodes") {
            let chunk = re_chunk::Chunk::from_arrow_msg(&arrow).expect("a chunk");
            entities.insert(chunk.entity_path().to_string().trim_start_matches('/').to_owned());
            timelines.extend(chunk.timelines().keys().map(|t| t.as_str().to_owned()));
            chunks += 1;
        }
    }
    (entities, timelines, chunks)
}
