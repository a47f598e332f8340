//! Resource limits applied while reading.

/// Bounds on what one read may consume. Every length read from the stream is checked against
/// the remaining input before it is used, and every allocation the reader makes (objects,
/// container slots, decoded array data, the output tree) is counted against
/// `max_alloc_bytes`, so a hostile file fails with [`crate::PickleError::LimitExceeded`] instead
/// of exhausting memory or time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest accepted input.
    pub max_input_bytes: usize,
    /// Approximate total bytes the reader may allocate (objects, array data, output tree).
    pub max_alloc_bytes: usize,
    /// Deepest MARK nesting, and deepest nesting of the output tree (which also stops cycles).
    pub max_depth: usize,
    /// Most items on the VM stack at once.
    pub max_stack: usize,
    /// Most distinct memo entries.
    pub max_memo: usize,
    /// Most elements in one array, tensor or storage.
    pub max_array_elements: usize,
    /// Most objects created by the VM, and separately most nodes in the output tree (values
    /// shared through the memo are copied into the tree, so this bounds memo amplification).
    pub max_nodes: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_input_bytes: 256 << 20,
            max_alloc_bytes: 1 << 30,
            max_depth: 1000,
            max_stack: 1 << 20,
            max_memo: 1 << 20,
            max_array_elements: 1 << 27,
            max_nodes: 1 << 21,
        }
    }
}
