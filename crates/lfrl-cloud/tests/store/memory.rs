//! What only `memory://` has: each opening is a new store, shared by its clones.

use lfrl_cloud::Store;

use crate::fixture::private;

#[test]
fn a_memory_store_is_shared_by_its_clones_only() {
    let store = Store::open("memory://").unwrap();
    let clone = store.clone();
    clone.upload_private_model(&private(1)).unwrap();
    assert_eq!(store.privates().unwrap().len(), 1);
    assert!(Store::open("memory://").unwrap().privates().unwrap().is_empty());
    assert_eq!(format!("{store:?}"), "Store { url: \"memory://\", .. }");
}
