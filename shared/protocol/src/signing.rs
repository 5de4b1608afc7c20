//! Signed teleprograms: every upload carries a sequence number and an ed25519
//! signature by the run's operator key; the rover runs only an upload whose
//! signature is valid for its configured public key and whose sequence number
//! is strictly greater than every one it has accepted before.
//!
//! The signed bytes are canonical ([`signed_bytes`]): a domain tag, the
//! protocol version, the sequence number and the postcard bytes of the program
//! (its id, tasks and route network), so that altering any of them, or
//! replaying the bytes under another protocol version, breaks the signature.

use ed25519_dalek::{Signature, Signer as _, SigningKey, VerifyingKey};

use crate::message::Message;
use crate::teleprogram::Teleprogram;

/// The domain tag that starts the signed bytes: a signature made for anything
/// else never verifies as a teleprogram's.
pub const DOMAIN: &[u8] = b"VAP teleprogram upload\0";

/// Length of a signature, bytes.
pub const SIGNATURE_LEN: usize = 64;

/// Why a key does not read.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// Not hexadecimal, or not 32 bytes.
    #[error("a key is 64 hexadecimal digits (32 bytes): {0}")]
    Format(String),
    /// 32 bytes that are not a point of the curve.
    #[error("not an ed25519 public key: {0}")]
    NotAKey(String),
}

fn key_bytes(hex_text: &str) -> Result<[u8; 32], KeyError> {
    let bytes = hex::decode(hex_text.trim()).map_err(|e| KeyError::Format(e.to_string()))?;
    bytes.try_into().map_err(|b: Vec<u8>| KeyError::Format(format!("{} bytes", b.len())))
}

/// The canonical bytes a teleprogram upload's signature covers.
pub fn signed_bytes(program: &Teleprogram, sequence: u64) -> Vec<u8> {
    let mut out = Vec::with_capacity(256);
    out.extend_from_slice(DOMAIN);
    out.extend_from_slice(&crate::PROTOCOL_VERSION.to_le_bytes());
    out.extend_from_slice(&sequence.to_le_bytes());
    // Postcard of plain data never fails (no maps with non-string keys, no
    // unsized sequences); an empty encoding would only make every signature fail.
    out.extend(postcard::to_stdvec(program).unwrap_or_default());
    out
}

/// The run's operator key (secret): it signs every upload.
#[derive(Clone)]
pub struct OperatorKey(SigningKey);

impl std::fmt::Debug for OperatorKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "OperatorKey(public {})", self.public().to_hex())
    }
}

impl OperatorKey {
    /// The key of 32 secret bytes (from the operating system's randomness, or a test's).
    pub fn from_secret_bytes(secret: [u8; 32]) -> Self {
        OperatorKey(SigningKey::from_bytes(&secret))
    }

    /// Reads the secret as 64 hexadecimal digits.
    pub fn from_hex(secret_hex: &str) -> Result<Self, KeyError> {
        Ok(Self::from_secret_bytes(key_bytes(secret_hex)?))
    }

    /// The secret as 64 hexadecimal digits (for the Earth station's configuration only).
    pub fn secret_hex(&self) -> String {
        hex::encode(self.0.to_bytes())
    }

    /// Its public key (for the rover's configuration).
    pub fn public(&self) -> OperatorPublicKey {
        OperatorPublicKey(self.0.verifying_key())
    }

    /// The signature of `program` under `sequence`.
    pub fn sign(&self, program: &Teleprogram, sequence: u64) -> Vec<u8> {
        self.0.sign(&signed_bytes(program, sequence)).to_bytes().to_vec()
    }

    /// The upload message: the program, its sequence number and its signature.
    pub fn upload(&self, program: Teleprogram, sequence: u64) -> Message {
        let signature = self.sign(&program, sequence);
        Message::TeleprogramUpload { program, sequence, signature }
    }
}

/// The operator's public key, which the rover is configured with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct OperatorPublicKey(VerifyingKey);

impl OperatorPublicKey {
    /// Reads the key as 64 hexadecimal digits.
    pub fn from_hex(public_hex: &str) -> Result<Self, KeyError> {
        let bytes = key_bytes(public_hex)?;
        VerifyingKey::from_bytes(&bytes).map(OperatorPublicKey).map_err(|e| KeyError::NotAKey(e.to_string()))
    }

    /// The key as 64 hexadecimal digits.
    pub fn to_hex(&self) -> String {
        hex::encode(self.0.as_bytes())
    }

    /// Whether `signature` is this key's over `program` and `sequence`.
    pub fn verify(&self, program: &Teleprogram, sequence: u64, signature: &[u8]) -> Result<(), UploadRefused> {
        let bytes: [u8; SIGNATURE_LEN] =
            signature.try_into().map_err(|_| UploadRefused::SignatureLength { found: signature.len() })?;
        self.0
            .verify_strict(&signed_bytes(program, sequence), &Signature::from_bytes(&bytes))
            .map_err(|_| UploadRefused::BadSignature { sequence })
    }
}

/// Why an upload is refused before its program is even validated.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum UploadRefused {
    /// The signature is not 64 bytes.
    #[error("signature refused: {found} bytes, not {SIGNATURE_LEN}")]
    SignatureLength {
        /// Its length.
        found: usize,
    },
    /// The signature is not the operator key's over this program and sequence number
    /// (forged, or the program or its sequence number altered on the way).
    #[error("signature refused: not the operator's signature of this program with sequence number {sequence}")]
    BadSignature {
        /// The sequence number it carried.
        sequence: u64,
    },
    /// A valid signature, but not a fresh sequence number (a replay).
    #[error("replay refused: sequence number {sequence} is not greater than {last}, the last accepted")]
    Replayed {
        /// The sequence number it carried.
        sequence: u64,
        /// The last sequence number accepted.
        last: u64,
    },
}

/// The rover's gate on uploads: the public key, and the last sequence number accepted.
#[derive(Clone, Debug)]
pub struct UploadGate {
    key: OperatorPublicKey,
    last: Option<u64>,
}

impl UploadGate {
    /// A gate that has accepted nothing yet.
    pub fn new(key: OperatorPublicKey) -> Self {
        UploadGate { key, last: None }
    }

    /// A gate that goes on from `last`, the last sequence number it accepted
    /// before (journalled by the rover: a restarted rover refuses a replay too).
    pub fn resume(key: OperatorPublicKey, last: Option<u64>) -> Self {
        UploadGate { key, last }
    }

    /// The last sequence number accepted.
    pub fn last(&self) -> Option<u64> {
        self.last
    }

    /// Admits an upload with a valid signature and a fresh sequence number, and
    /// remembers the number (a later upload must carry a greater one); refuses
    /// anything else and remembers nothing.
    pub fn admit(&mut self, program: &Teleprogram, sequence: u64, signature: &[u8]) -> Result<(), UploadRefused> {
        self.key.verify(program, sequence, signature)?;
        if let Some(last) = self.last
            && sequence <= last
        {
            return Err(UploadRefused::Replayed { sequence, last });
        }
        self.last = Some(sequence);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::teleprogram::{Task, TaskAction};

    fn program(id: &str) -> Teleprogram {
        Teleprogram {
            id: id.into(),
            tasks: vec![Task { id: "w".into(), action: TaskAction::Wait { duration_s: 5.0 } }],
            network: None,
            map: None,
        }
    }

    fn key(b: u8) -> OperatorKey {
        OperatorKey::from_secret_bytes([b; 32])
    }

    #[test]
    fn a_signed_upload_passes_once_and_its_replay_is_refused() {
        let k = key(7);
        let mut gate = UploadGate::new(k.public());
        let p = program("p");
        let sig = k.sign(&p, 1);
        assert_eq!(sig.len(), SIGNATURE_LEN);
        assert_eq!(gate.admit(&p, 1, &sig), Ok(()));
        assert_eq!(gate.admit(&p, 1, &sig), Err(UploadRefused::Replayed { sequence: 1, last: 1 }));
        // An older number, validly signed, is a replay too; a newer one passes.
        assert_eq!(gate.admit(&p, 0, &k.sign(&p, 0)), Err(UploadRefused::Replayed { sequence: 0, last: 1 }));
        assert_eq!(gate.admit(&p, 5, &k.sign(&p, 5)), Ok(()));
        assert_eq!(gate.last(), Some(5));
        // A gate resumed from the journalled number refuses what the first one accepted.
        let mut resumed = UploadGate::resume(k.public(), gate.last());
        assert_eq!(resumed.admit(&p, 5, &k.sign(&p, 5)), Err(UploadRefused::Replayed { sequence: 5, last: 5 }));
        assert_eq!(resumed.admit(&p, 6, &k.sign(&p, 6)), Ok(()));
    }

    #[test]
    fn forged_or_altered_uploads_are_refused_and_change_nothing() {
        let k = key(7);
        let mut gate = UploadGate::new(k.public());
        let p = program("p");
        let sig = k.sign(&p, 3);
        // Another key's signature.
        assert_eq!(gate.admit(&p, 3, &key(8).sign(&p, 3)), Err(UploadRefused::BadSignature { sequence: 3 }));
        // The program altered: its id, a task's duration.
        assert!(gate.admit(&program("q"), 3, &sig).is_err());
        let mut longer = p.clone();
        longer.tasks[0].action = TaskAction::Wait { duration_s: 6.0 };
        assert!(gate.admit(&longer, 3, &sig).is_err());
        // The sequence number altered, the signature truncated or flipped.
        assert_eq!(gate.admit(&p, 4, &sig), Err(UploadRefused::BadSignature { sequence: 4 }));
        assert_eq!(gate.admit(&p, 3, &sig[..63]), Err(UploadRefused::SignatureLength { found: 63 }));
        let mut flipped = sig.clone();
        flipped[10] ^= 1;
        assert!(gate.admit(&p, 3, &flipped).is_err());
        assert_eq!(gate.last(), None, "a refusal remembers nothing");
        assert_eq!(gate.admit(&p, 3, &sig), Ok(()));
    }

    #[test]
    fn keys_read_back_from_hex_and_bad_ones_are_named() {
        let k = key(9);
        assert_eq!(OperatorKey::from_hex(&k.secret_hex()).unwrap().public(), k.public());
        assert_eq!(OperatorPublicKey::from_hex(&k.public().to_hex()).unwrap(), k.public());
        assert!(matches!(OperatorPublicKey::from_hex("abcd"), Err(KeyError::Format(_))));
        assert!(matches!(OperatorPublicKey::from_hex("zz"), Err(KeyError::Format(_))));
        assert!(format!("{k:?}").contains("public"), "the secret never shows in Debug");
        assert!(!format!("{k:?}").contains(&k.secret_hex()));
    }

    #[test]
    fn the_signed_bytes_are_canonical() {
        let p = program("p");
        assert_eq!(signed_bytes(&p, 1), signed_bytes(&p.clone(), 1));
        assert_ne!(signed_bytes(&p, 1), signed_bytes(&p, 2));
        assert!(signed_bytes(&p, 1).starts_with(DOMAIN));
    }
}
