//! A fixed-capacity tree: an arena of nodes with `u16` handles, parent,
//! first-child and next-sibling links, and a free list so that removed nodes
//! return their storage. Capacity is a const generic; storage is inline.
//! Inserting into a full tree gives the payload back as `Err(data)`.

/// Handle of a node in a [`Tree`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct NodeId(pub u16);

const NONE: u16 = u16::MAX;

#[derive(Clone, Copy, Debug)]
struct Slot<T> {
    data: T,
    parent: u16,
    first_child: u16,
    next_sibling: u16,
    alive: bool,
}

/// An arena tree of at most `CAP` (< 65535) nodes carrying payloads `T`.
#[derive(Clone, Debug)]
pub struct Tree<T: Copy, const CAP: usize> {
    slots: heapless::Vec<Slot<T>, CAP>,
    free_head: u16,
    len: usize,
    root: u16,
}

impl<T: Copy, const CAP: usize> Default for Tree<T, CAP> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Copy, const CAP: usize> Tree<T, CAP> {
    const CAP_OK: () = assert!(
        CAP < u16::MAX as usize,
        "Tree capacity must fit a u16 handle"
    );

    /// An empty tree.
    pub const fn new() -> Self {
        #[allow(clippy::let_unit_value)]
        let () = Self::CAP_OK;
        Self {
            slots: heapless::Vec::new(),
            free_head: NONE,
            len: 0,
            root: NONE,
        }
    }

    /// Remove every node.
    pub fn clear(&mut self) {
        self.slots.clear();
        self.free_head = NONE;
        self.len = 0;
        self.root = NONE;
    }

    /// Live nodes.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the tree has no node.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Maximum number of nodes.
    pub const fn capacity(&self) -> usize {
        CAP
    }

    /// Whether an insert would fail.
    pub fn is_full(&self) -> bool {
        self.len >= CAP
    }

    /// The root, if any.
    pub fn root(&self) -> Option<NodeId> {
        (self.root != NONE).then_some(NodeId(self.root))
    }

    fn alloc(&mut self, slot: Slot<T>) -> Result<u16, T> {
        if self.free_head != NONE {
            let i = self.free_head;
            self.free_head = self.slots[i as usize].next_sibling;
            self.slots[i as usize] = slot;
            self.len += 1;
            Ok(i)
        } else {
            let i = self.slots.len() as u16;
            self.slots.push(slot).map_err(|s| s.data)?;
            self.len += 1;
            Ok(i)
        }
    }

    /// Clear the tree and insert `data` as its root.
    pub fn set_root(&mut self, data: T) -> Result<NodeId, T> {
        self.clear();
        let i = self.alloc(Slot {
            data,
            parent: NONE,
            first_child: NONE,
            next_sibling: NONE,
            alive: true,
        })?;
        self.root = i;
        Ok(NodeId(i))
    }

    /// Whether `id` names a live node.
    pub fn contains(&self, id: NodeId) -> bool {
        self.slots.get(id.0 as usize).is_some_and(|s| s.alive)
    }

    /// Add a child under `parent`. A full tree (or a dead parent) gives `data` back.
    pub fn insert(&mut self, parent: NodeId, data: T) -> Result<NodeId, T> {
        if !self.contains(parent) {
            return Err(data);
        }
        let first = self.slots[parent.0 as usize].first_child;
        let i = self.alloc(Slot {
            data,
            parent: parent.0,
            first_child: NONE,
            next_sibling: first,
            alive: true,
        })?;
        self.slots[parent.0 as usize].first_child = i;
        Ok(NodeId(i))
    }

    /// The payload of a live node.
    pub fn get(&self, id: NodeId) -> Option<&T> {
        self.slots
            .get(id.0 as usize)
            .filter(|s| s.alive)
            .map(|s| &s.data)
    }

    /// The payload of a live node, mutably.
    pub fn get_mut(&mut self, id: NodeId) -> Option<&mut T> {
        self.slots
            .get_mut(id.0 as usize)
            .filter(|s| s.alive)
            .map(|s| &mut s.data)
    }

    /// The parent of a live node (`None` for the root).
    pub fn parent(&self, id: NodeId) -> Option<NodeId> {
        let s = self.slots.get(id.0 as usize).filter(|s| s.alive)?;
        (s.parent != NONE).then_some(NodeId(s.parent))
    }

    /// Whether a live node has no children.
    pub fn is_leaf(&self, id: NodeId) -> bool {
        self.slots
            .get(id.0 as usize)
            .is_some_and(|s| s.alive && s.first_child == NONE)
    }

    /// The children of a node (most recent first).
    pub fn children(&self, id: NodeId) -> Children<'_, T, CAP> {
        let next = self
            .slots
            .get(id.0 as usize)
            .filter(|s| s.alive)
            .map_or(NONE, |s| s.first_child);
        Children { tree: self, next }
    }

    /// The most recent child of a live node.
    pub fn first_child(&self, id: NodeId) -> Option<NodeId> {
        let s = self.slots.get(id.0 as usize).filter(|s| s.alive)?;
        (s.first_child != NONE).then_some(NodeId(s.first_child))
    }

    /// The next child of a live node's parent after it.
    pub fn next_sibling(&self, id: NodeId) -> Option<NodeId> {
        let s = self.slots.get(id.0 as usize).filter(|s| s.alive)?;
        (s.next_sibling != NONE).then_some(NodeId(s.next_sibling))
    }

    /// The node after `id` in a pre-order walk of `top`'s descendants:
    /// `id`'s first child when `descend`, else (skipping `id`'s subtree) the
    /// next sibling of `id` or of its nearest ancestor below `top` that has
    /// one; `None` once the walk is done. Why: a walk needs no stack, so no
    /// depth or fan-out is too large for it, and a walker may remove `id`'s
    /// subtree after taking the next node with `descend == false`.
    pub fn next_in_subtree(&self, id: NodeId, top: NodeId, descend: bool) -> Option<NodeId> {
        if descend {
            if let Some(c) = self.first_child(id) {
                return Some(c);
            }
        }
        let mut n = id;
        // At most one step up per level: bounded by the tree's size.
        for _ in 0..=self.len {
            if n == top {
                return None;
            }
            if let Some(s) = self.next_sibling(n) {
                return Some(s);
            }
            n = self.parent(n)?;
        }
        None
    }

    /// Every live node with its payload, in storage order.
    pub fn iter(&self) -> impl Iterator<Item = (NodeId, &T)> + '_ {
        self.slots
            .iter()
            .enumerate()
            .filter(|(_, s)| s.alive)
            .map(|(i, s)| (NodeId(i as u16), &s.data))
    }

    fn unlink(&mut self, id: u16) {
        let p = self.slots[id as usize].parent;
        if p == NONE {
            return;
        }
        let next = self.slots[id as usize].next_sibling;
        if self.slots[p as usize].first_child == id {
            self.slots[p as usize].first_child = next;
        } else {
            let mut c = self.slots[p as usize].first_child;
            while c != NONE {
                if self.slots[c as usize].next_sibling == id {
                    self.slots[c as usize].next_sibling = next;
                    break;
                }
                c = self.slots[c as usize].next_sibling;
            }
        }
        self.slots[id as usize].parent = NONE;
        self.slots[id as usize].next_sibling = NONE;
    }

    fn release(&mut self, id: u16) {
        let s = &mut self.slots[id as usize];
        s.alive = false;
        s.first_child = NONE;
        s.parent = NONE;
        s.next_sibling = self.free_head;
        self.free_head = id;
        self.len -= 1;
    }

    /// Remove a leaf; returns `false` (and changes nothing) for a node with
    /// children, a dead handle or the root.
    pub fn remove_leaf(&mut self, id: NodeId) -> bool {
        if !self.is_leaf(id) || id.0 == self.root {
            return false;
        }
        self.unlink(id.0);
        self.release(id.0);
        true
    }

    /// Remove a node and all its descendants, calling `on_remove` for each;
    /// returns how many were removed. Iterative: no recursion, no stack.
    pub fn remove_subtree(&mut self, id: NodeId, mut on_remove: impl FnMut(NodeId, &T)) -> usize {
        if !self.contains(id) {
            return 0;
        }
        if id.0 == self.root {
            let n = self.len;
            for (i, s) in self.slots.iter().enumerate() {
                if s.alive {
                    on_remove(NodeId(i as u16), &s.data);
                }
            }
            self.clear();
            return n;
        }
        self.unlink(id.0);
        // Detached subtree: repeatedly descend to a leaf and release it.
        let mut removed = 0;
        let mut cur = id.0;
        loop {
            let fc = self.slots[cur as usize].first_child;
            if fc != NONE {
                cur = fc;
                continue;
            }
            let parent = self.slots[cur as usize].parent;
            let next = self.slots[cur as usize].next_sibling;
            on_remove(NodeId(cur), &self.slots[cur as usize].data);
            self.release(cur);
            removed += 1;
            if cur == id.0 {
                return removed;
            }
            // `cur` was its parent's first child; pop it.
            self.slots[parent as usize].first_child = next;
            cur = parent;
        }
    }

    /// Move a non-root node (with its subtree) under `new_parent`. Refuses
    /// dead handles and moves that would create a cycle.
    pub fn reparent(&mut self, id: NodeId, new_parent: NodeId) -> bool {
        if !self.contains(id) || !self.contains(new_parent) || id.0 == self.root {
            return false;
        }
        let mut a = Some(new_parent);
        while let Some(n) = a {
            if n == id {
                return false;
            }
            a = self.parent(n);
        }
        self.unlink(id.0);
        let first = self.slots[new_parent.0 as usize].first_child;
        self.slots[id.0 as usize].parent = new_parent.0;
        self.slots[id.0 as usize].next_sibling = first;
        self.slots[new_parent.0 as usize].first_child = id.0;
        true
    }

    /// Depth of a node (root is 0), or `None` for a dead handle.
    pub fn depth(&self, id: NodeId) -> Option<usize> {
        if !self.contains(id) {
            return None;
        }
        let mut d = 0;
        let mut n = id;
        while let Some(p) = self.parent(n) {
            d += 1;
            n = p;
        }
        Some(d)
    }
}

/// Iterator over a node's children.
pub struct Children<'a, T: Copy, const CAP: usize> {
    tree: &'a Tree<T, CAP>,
    next: u16,
}

impl<T: Copy, const CAP: usize> Iterator for Children<'_, T, CAP> {
    type Item = NodeId;
    fn next(&mut self) -> Option<NodeId> {
        if self.next == NONE {
            return None;
        }
        let id = self.next;
        self.next = self.tree.slots[id as usize].next_sibling;
        Some(NodeId(id))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn insert_remove_and_reuse() {
        let mut t = Tree::<u32, 4>::new();
        let r = t.set_root(0).unwrap();
        let a = t.insert(r, 1).unwrap();
        let b = t.insert(a, 2).unwrap();
        let c = t.insert(a, 3).unwrap();
        assert!(t.is_full());
        assert_eq!(t.insert(r, 9), Err(9));
        assert_eq!(t.children(a).collect::<std::vec::Vec<_>>(), vec![c, b]);
        assert!(!t.remove_leaf(a), "not a leaf");
        assert!(!t.remove_leaf(r), "root stays");
        assert!(t.remove_leaf(b));
        let d = t.insert(r, 4).unwrap();
        assert_eq!(d, b, "freed slot reused");
        assert_eq!(t.depth(c), Some(2));
        let mut seen = vec![];
        assert_eq!(t.remove_subtree(a, |id, _| seen.push(id)), 2);
        assert_eq!(t.len(), 2);
        assert!(!t.contains(c) && t.contains(d));
    }

    #[test]
    fn reparent_refuses_cycles() {
        let mut t = Tree::<u8, 8>::new();
        let r = t.set_root(0).unwrap();
        let a = t.insert(r, 1).unwrap();
        let b = t.insert(a, 2).unwrap();
        let c = t.insert(r, 3).unwrap();
        assert!(!t.reparent(a, b));
        assert!(t.reparent(b, c));
        assert_eq!(t.parent(b), Some(c));
        assert!(t.children(a).next().is_none());
    }

    #[derive(Debug, Clone)]
    enum Op {
        Insert(u16),
        RemoveLeaf(u16),
        RemoveSubtree(u16),
        Reparent(u16, u16),
    }

    fn op() -> impl Strategy<Value = Op> {
        prop_oneof![
            (0u16..40).prop_map(Op::Insert),
            (0u16..40).prop_map(Op::RemoveLeaf),
            (0u16..40).prop_map(Op::RemoveSubtree),
            (0u16..40, 0u16..40).prop_map(|(a, b)| Op::Reparent(a, b)),
        ]
    }

    proptest! {
        /// After any sequence of operations: the live count matches, every
        /// live node reaches the root through live parents, and each child
        /// list names exactly the nodes whose parent it is.
        #[test]
        fn invariants_hold(ops in prop::collection::vec(op(), 1..200)) {
            let mut t = Tree::<u16, 32>::new();
            let root = t.set_root(0).unwrap();
            for op in ops {
                match op {
                    Op::Insert(p) => { let _ = t.insert(NodeId(p), p); }
                    Op::RemoveLeaf(i) => { t.remove_leaf(NodeId(i)); }
                    Op::RemoveSubtree(i) => { if NodeId(i) != root { t.remove_subtree(NodeId(i), |_, _| {}); } }
                    Op::Reparent(a, b) => { t.reparent(NodeId(a), NodeId(b)); }
                }
                let live: std::vec::Vec<_> = t.iter().map(|(id, _)| id).collect();
                prop_assert_eq!(live.len(), t.len());
                // The stackless walk visits every descendant of the root once.
                let mut walked = std::collections::BTreeSet::new();
                let mut at = t.first_child(root);
                while let Some(n) = at {
                    prop_assert!(walked.insert(n));
                    at = t.next_in_subtree(n, root, true);
                }
                prop_assert_eq!(walked.len(), t.len() - 1);
                prop_assert!(t.len() <= 32);
                for &id in &live {
                    prop_assert!(t.depth(id).unwrap() < 32);
                    if id != root {
                        let p = t.parent(id).unwrap();
                        prop_assert!(t.contains(p));
                        prop_assert!(t.children(p).any(|c| c == id));
                    }
                    for c in t.children(id) {
                        prop_assert_eq!(t.parent(c), Some(id));
                    }
                }
            }
        }
    }
}
