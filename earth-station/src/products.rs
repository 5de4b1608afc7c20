//! The rover's products as files in the run folder, for a user to open:
//! `products/<program>/<task>/<file_name>`, from each [`Message::DataProduct`]
//! that came down (its `product_id` is `<program>/<task>/<file_name>`).
//!
//! The names come from Mars, so they are checked before they touch the disk:
//! each of program, task and file name is 1 to 128 characters of `A-Z a-z 0-9 .
//! _ -`, not starting with a dot. A product whose names are not is refused with
//! the reason (it stays in the store, with every record, and in the API). A file
//! is written whole (to a temporary name, then renamed), so a file in `products/`
//! is never half written; the same product again (a retransmission the transport
//! could not tell apart) overwrites it with the same bytes.

use std::path::{Path, PathBuf};

use vap_protocol::Message;

/// The folder of the run where products are written.
pub const DIR: &str = "products";

/// Why a product was not written.
#[derive(Debug, thiserror::Error)]
pub enum ProductError {
    /// A name is not a safe file name.
    #[error(
        "product {product_id:?}: {what} {name:?} is not 1-128 characters of A-Z a-z 0-9 . _ - (not starting with a dot)"
    )]
    BadName {
        /// The product's id.
        product_id: String,
        /// Which name.
        what: &'static str,
        /// The name.
        name: String,
    },
    /// The id is not `<program>/<task>/<file_name>`.
    #[error("product {product_id:?}: the id is not <program>/<task>/<file_name> with file name {file_name:?}")]
    BadId {
        /// The product's id.
        product_id: String,
        /// Its file name.
        file_name: String,
    },
    /// Writing failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

fn safe(name: &str) -> bool {
    (1..=128).contains(&name.len())
        && !name.starts_with('.')
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

/// Where a product's file goes under `run_dir`, or why it cannot.
pub fn path_of(run_dir: &Path, product_id: &str, file_name: &str) -> Result<PathBuf, ProductError> {
    let parts: Vec<&str> = product_id.split('/').collect();
    let [program, task, last] = parts.as_slice() else {
        return Err(ProductError::BadId { product_id: product_id.into(), file_name: file_name.into() });
    };
    if *last != file_name {
        return Err(ProductError::BadId { product_id: product_id.into(), file_name: file_name.into() });
    }
    for (what, name) in [("program", *program), ("task", *task), ("file name", file_name)] {
        if !safe(name) {
            return Err(ProductError::BadName { product_id: product_id.into(), what, name: name.into() });
        }
    }
    Ok(run_dir.join(DIR).join(program).join(task).join(file_name))
}

/// Writes the file of a data product under `run_dir`; `None` for any other message.
pub fn write(run_dir: &Path, message: &Message) -> Option<Result<PathBuf, ProductError>> {
    let Message::DataProduct { product_id, file_name, data, .. } = message else { return None };
    Some(path_of(run_dir, product_id, file_name).and_then(|path| {
        let io = |source| ProductError::Io { path: path.clone(), source };
        std::fs::create_dir_all(path.parent().expect("a product path has a folder")).map_err(io)?;
        let tmp = path.with_extension("part");
        std::fs::write(&tmp, data).map_err(io)?;
        std::fs::rename(&tmp, &path).map_err(io)?;
        Ok(path)
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn product(id: &str, file: &str) -> Message {
        Message::DataProduct {
            product_id: id.into(),
            description: "d".into(),
            file_name: file.into(),
            media_type: "image/png".into(),
            priority: 1,
            data: vec![1, 2, 3],
        }
    }

    #[test]
    fn a_product_lands_under_products_program_task() {
        let dir = tempfile::tempdir().unwrap();
        let path = write(dir.path(), &product("sol-1/rocks-send/site-ortho.png", "site-ortho.png")).unwrap().unwrap();
        assert_eq!(path, dir.path().join("products/sol-1/rocks-send/site-ortho.png"));
        assert_eq!(std::fs::read(&path).unwrap(), [1, 2, 3]);
        assert!(!path.with_extension("part").exists());
        assert!(
            write(
                dir.path(),
                &Message::Heartbeat { node: vap_protocol::Node::Rover, started: vap_clock::MissionTime(0) }
            )
            .is_none()
        );
    }

    #[test]
    fn names_from_mars_that_could_escape_the_folder_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        for (id, file) in [
            ("p/t/../../etc", "../../etc"),
            ("p/../x", "x"),
            ("p/t/.hidden", ".hidden"),
            ("p/t/a b", "a b"),
            ("p/t/x", "y"),
            ("p/x", "x"),
            ("p/t/", ""),
        ] {
            let r = write(dir.path(), &product(id, file)).unwrap();
            assert!(r.is_err(), "{id} {file}");
        }
        assert!(!dir.path().join(DIR).exists(), "nothing written");
    }
}
