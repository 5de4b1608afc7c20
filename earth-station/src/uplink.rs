//! The one way a teleprogram leaves Earth, for the automatic upload and the
//! operator's alike: the stored program takes the next sequence number (in the
//! store, so a restarted station never reuses one), is signed with the run's
//! operator key ([`vap_protocol::signing`]) and sent up through the reliable
//! transport (`vap-transport`: numbered on the command stream and journalled in
//! the store before it leaves, sent again until the rover acknowledges it). The
//! store's part runs on a blocking thread and is committed before the upload leaves.

use vap_net::Outbox;
use vap_protocol::keys::{self, Direction};
use vap_protocol::signing::OperatorKey;
use vap_protocol::{Envelope, MessageKind, Node, Priority};
use vap_transport::{Endpoint, TransportConfig};

use crate::api::{Hub, UploadError};
use crate::store::ProgramRow;

/// Signs and sends the stored program `id`; returns what was sent and the program as it now stands.
///
/// The store's transaction (the sequence number taken, the program marked
/// uploaded, the transport's state journalled with the upload numbered in it)
/// runs on a blocking thread ([`Hub::blocking`]) and is committed before the
/// upload leaves: the transport goes there with it and comes back.
pub async fn upload(
    hub: &Hub,
    key: &OperatorKey,
    outbox: &Outbox,
    transport: &mut Endpoint<Envelope>,
    id: &str,
) -> Result<(Envelope, ProgramRow), UploadError> {
    let failed = |e: &dyn std::fmt::Display| UploadError::Failed(e.to_string());
    let now = hub.now();
    // Signed and numbered on the transport's command stream in the transaction
    // that takes the sequence number: marked uploaded exactly when journalled to go.
    let mut moved = std::mem::replace(transport, Endpoint::new(TransportConfig::default()));
    let (key, name) = (key.clone(), id.to_string());
    let (begun, moved) = hub
        .blocking(move |store| {
            let numbered = |program, sequence| {
                let first = Envelope::new(Node::EarthStation, 0, now, key.upload(program, sequence));
                let size = vap_protocol::encode(&first).map(|b| b.len() as u64).map_err(|e| e.to_string())?;
                let reliable = moved.send(now, Priority::Command, first.clone(), size).map_err(|e| e.to_string())?;
                Ok(((first, reliable, sequence), Some((crate::TRANSPORT_JOURNAL, moved.state_bytes()))))
            };
            let begun = match store.begin_upload_with(&name, now, numbered) {
                Ok(Some(b)) => Ok(b),
                Ok(None) => Err(UploadError::NotFound(name.clone())),
                Err(crate::store::StoreError::Duplicate(_)) => {
                    let status = store.program(&name).ok().flatten().map(|r| r.status.name().to_string());
                    Err(UploadError::NotStored { id: name.clone(), status: status.unwrap_or_default() })
                }
                Err(e) => Err(failed(&e)),
            };
            (begun, moved)
        })
        .await;
    *transport = moved;
    let (first, reliable, sequence) = begun?;
    let key_expr = keys::carried_key(Direction::Uplink, MessageKind::TeleprogramUpload);
    let env = outbox.send_reliable(&key_expr, first.body, reliable).await.map_err(|e| failed(&e))?;
    tracing::info!(sent = %env.sent, program = %id, sequence, "teleprogram signed and uploaded");
    let name = id.to_string();
    let row = hub.blocking(move |store| store.program(&name)).await.map_err(|e| failed(&e))?;
    Ok((env, row.ok_or_else(|| UploadError::NotFound(id.into()))?))
}
