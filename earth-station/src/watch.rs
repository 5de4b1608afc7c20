//! The JSON mirror for outside watchers (`docs/watch.md`): every record the
//! station stores is published on the Earth network under
//! `vap/earth/watch/<kind>` ([`vap_protocol::keys::WATCH_ALL`]) as the same JSON
//! object the API streams. Best effort: publishing drops rather than waits when
//! a watcher is slow, and a failure is logged, never fatal: watching never
//! slows or stops the mission.

use vap_net::Session;
use vap_protocol::keys;

use crate::store::Record;

/// Publishes `record` on its mirror key.
pub async fn mirror(session: &Session, record: &Record) {
    let key = keys::watch_key(&record.kind);
    let json = match serde_json::to_vec(record) {
        Ok(j) => j,
        Err(e) => {
            tracing::warn!(%key, error = %e, "watch mirror: the record does not serialise");
            return;
        }
    };
    if let Err(e) = vap_net::put_best_effort(session, &key, json).await {
        tracing::warn!(%key, error = %e, "watch mirror: not published");
    }
}
