//! Where each key and value of a YAML document stands (line, column), so that every spec error can point at the
//! text, including the errors serde_yaml reports without a location (missing fields, inside tagged enums).
//!
//! The index is built in one pass over the parser's events with an explicit stack (never a recursive walk), so a
//! hostile document cannot overflow the stack: a collection nested deeper than [`MAX_DEPTH`] stops the pass and is
//! reported before serde_yaml sees the text. The same pass finds duplicate keys at the duplicate's own position
//! (serde_yaml reports them at the enclosing mapping). Paths are stored as a tree of segments, so memory grows with
//! the document's size, not with its size times its depth or key lengths.

use std::collections::HashMap;

use yaml_rust2::parser::{Event, Parser};
use yaml_rust2::scanner::Marker;

/// How deeply collections may nest in a spec. The deepest shipped spec nests 4 levels; serde_yaml's own limit is
/// 128, so a document within this one is never refused for depth by it.
pub(crate) const MAX_DEPTH: usize = 64;

/// At most this many duplicate keys are recorded.
const MAX_DUPLICATES: usize = 20;

/// A 1-based line and column in the spec file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Location {
    pub line: usize,
    pub column: usize,
}

impl Default for Location {
    fn default() -> Self {
        Location::START
    }
}

impl Location {
    pub(crate) const START: Location = Location { line: 1, column: 1 };

    /// The earlier of `self` and `other`.
    fn earlier(self, other: Location) -> Location {
        if (other.line, other.column) < (self.line, self.column) {
            other
        } else {
            self
        }
    }

    /// The line and column (in characters) of byte `offset` of `text`.
    pub(crate) fn of_offset(text: &[u8], offset: usize) -> Location {
        let before = &text[..offset.min(text.len())];
        let line_start = before.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        let line = 1 + before.iter().filter(|&&b| b == b'\n').count();
        // Count characters, not bytes: continuation bytes (10xxxxxx) do not start one.
        let column = 1 + before[line_start..].iter().filter(|&&b| b & 0xc0 != 0x80).count();
        Location { line, column }
    }
}

/// A key written twice in one mapping.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Duplicate {
    /// The dotted path of the key.
    pub path: String,
    /// Where the second (and later) occurrence is written.
    pub at: Location,
    /// Where the first one is.
    pub first: Location,
}

/// Why indexing stopped before the end of the document.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) enum IndexStop {
    /// A collection starts `MAX_DEPTH + 1` levels deep here.
    TooDeep(Location),
    /// The parser found a syntax error (serde_yaml reports it in its own words).
    Syntax,
}

/// One segment of a field path: a mapping key or a sequence index.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
enum Segment {
    Key(Box<str>),
    Index(u32),
}

/// Positions of one node of the document.
#[derive(Clone, Copy, Debug, Default)]
struct Marks {
    /// Where its key is written (mapping entries only).
    key: Option<Location>,
    /// Where its value starts.
    value: Option<Location>,
}

/// Positions by dotted field path (`data.generator.kind`, `control.q.0`).
#[derive(Debug, Default, Clone)]
pub(crate) struct PositionIndex {
    /// Node 0 is the document; the others are reached through `children`.
    nodes: Vec<Marks>,
    children: HashMap<(u32, Segment), u32>,
    duplicates: Vec<Duplicate>,
    stop: Option<IndexStop>,
    /// Where the text ends: the parser marks an empty value at the very end of a text on the line after the last.
    end: Location,
}

/// An open collection while indexing.
enum Frame {
    /// A mapping; `key` is the node of the entry whose value comes next, once its key has been read.
    Map {
        node: u32,
        key: Option<u32>,
    },
    Seq {
        node: u32,
        next: u32,
    },
}

fn location(mark: Marker) -> Location {
    Location { line: mark.line(), column: mark.col() + 1 }
}

impl PositionIndex {
    /// Indexes `text` in one linear pass; it stops at a syntax error (the index then holds what came before) or at
    /// a collection nested deeper than [`MAX_DEPTH`] (see [`PositionIndex::stop`]).
    pub(crate) fn build(text: &str) -> Self {
        let mut index = PositionIndex { nodes: vec![Marks::default()], ..Default::default() };
        index.end = Location::of_offset(text.as_bytes(), text.len());
        let end = index.end;
        let at = |mark: Marker| end.earlier(location(mark));
        let mut stack: Vec<Frame> = Vec::new();
        let mut parser = Parser::new_from_str(text);
        let mut documents = 0;
        loop {
            let (event, mark) = match parser.next_token() {
                Ok(e) => e,
                // The scanner reads ahead through flow collections and has a depth limit of its own (255).
                Err(e) if e.info() == "recursion limit exceeded" => {
                    index.stop = Some(IndexStop::TooDeep(at(*e.marker())));
                    break;
                }
                Err(_) => {
                    index.stop = Some(IndexStop::Syntax);
                    break;
                }
            };
            match event {
                Event::StreamEnd => break,
                // serde_yaml refuses a stream of several documents; only the first is indexed.
                Event::DocumentStart => {
                    documents += 1;
                    if documents > 1 {
                        break;
                    }
                }
                Event::Scalar(text, ..) => {
                    index.node(&mut stack, Some(&text), mark);
                }
                Event::Alias(_) => {
                    index.node(&mut stack, None, mark);
                }
                Event::MappingStart(..) | Event::SequenceStart(..) => {
                    if stack.len() >= MAX_DEPTH {
                        index.stop = Some(IndexStop::TooDeep(at(mark)));
                        break;
                    }
                    let node = index.node(&mut stack, None, mark).unwrap_or_else(|| index.detached());
                    stack.push(if matches!(event, Event::MappingStart(..)) {
                        Frame::Map { node, key: None }
                    } else {
                        Frame::Seq { node, next: 0 }
                    });
                }
                Event::MappingEnd | Event::SequenceEnd => {
                    stack.pop();
                }
                _ => {}
            }
        }
        index
    }

    /// A node that no path reaches (the value under a key that is not a scalar).
    fn detached(&mut self) -> u32 {
        self.nodes.push(Marks::default());
        (self.nodes.len() - 1) as u32
    }

    /// The child of `parent` at `segment`, made if new; `Err` with the existing one when it was there (a duplicate key).
    fn child(&mut self, parent: u32, segment: Segment) -> Result<u32, u32> {
        let next = self.nodes.len() as u32;
        match self.children.entry((parent, segment)) {
            std::collections::hash_map::Entry::Occupied(e) => Err(*e.get()),
            std::collections::hash_map::Entry::Vacant(e) => {
                e.insert(next);
                self.nodes.push(Marks::default());
                Ok(next)
            }
        }
    }

    /// Records a node that starts at `mark`: a value (its node is returned) or a mapping key (`None`).
    fn node(&mut self, stack: &mut [Frame], scalar_key: Option<&str>, mark: Marker) -> Option<u32> {
        let at = self.end.earlier(location(mark));
        let node = match stack.last_mut() {
            None => 0,
            Some(Frame::Seq { node, next }) => {
                let parent = *node;
                let i = *next;
                *next = next.saturating_add(1);
                self.child(parent, Segment::Index(i)).unwrap_or_else(|n| n)
            }
            Some(Frame::Map { node, key }) => match key.take() {
                Some(entry) => entry,
                None => {
                    let parent = *node;
                    // Only a scalar key can name a field; the value under another key is reachable by no path.
                    let entry = match scalar_key {
                        Some(k) => match self.child(parent, Segment::Key(k.into())) {
                            Ok(n) => n,
                            Err(first) => {
                                // Only the first few are kept: more would not be reported, and each costs a search.
                                if self.duplicates.len() < MAX_DUPLICATES {
                                    let first = self.nodes[first as usize].key.unwrap_or(at);
                                    let path = self.path_of(parent, k);
                                    self.duplicates.push(Duplicate { path, at, first });
                                }
                                self.detached()
                            }
                        },
                        None => self.detached(),
                    };
                    self.nodes[entry as usize].key = Some(at);
                    *key = Some(entry);
                    return None;
                }
            },
        };
        self.nodes[node as usize].value = Some(at);
        Some(node)
    }

    /// The dotted path of key `k` under `parent` (only built for a duplicate, so a reverse search is fine).
    fn path_of(&self, parent: u32, k: &str) -> String {
        let mut parts = vec![k.to_string()];
        let mut node = parent;
        while node != 0 {
            let Some(((up, segment), _)) = self.children.iter().find(|(_, &child)| child == node) else { break };
            parts.push(match segment {
                Segment::Key(s) => s.to_string(),
                Segment::Index(i) => i.to_string(),
            });
            node = *up;
        }
        parts.reverse();
        parts.join(".")
    }

    /// The nodes along `path`, as far as it is written.
    fn walk<'a>(&'a self, path: &'a str) -> impl Iterator<Item = u32> + 'a {
        let mut node = 0u32;
        let mut segments = path.split('.').filter(|s| !s.is_empty());
        std::iter::from_fn(move || {
            let s = segments.next()?;
            let by_key = self.children.get(&(node, Segment::Key(s.into())));
            let by_index = || s.parse::<u32>().ok().and_then(|i| self.children.get(&(node, Segment::Index(i))));
            node = *by_key.or_else(by_index)?;
            Some(node)
        })
    }

    /// The node at `path`, if it is written.
    fn find(&self, path: &str) -> Option<u32> {
        let wanted = path.split('.').filter(|s| !s.is_empty()).count();
        let mut found = (0, 0u32);
        for (i, node) in self.walk(path).enumerate() {
            found = (i + 1, node);
        }
        (found.0 == wanted).then_some(found.1)
    }

    /// Where the key of `path` is written.
    pub(crate) fn key(&self, path: &str) -> Option<Location> {
        self.nodes[self.find(path)? as usize].key
    }

    /// Where the value of `path` starts.
    pub(crate) fn value(&self, path: &str) -> Option<Location> {
        self.nodes[self.find(path)? as usize].value
    }

    /// The key of `path`, else of its nearest written ancestor; the document start when nothing matches.
    pub(crate) fn nearest_key(&self, path: &str) -> Location {
        self.walk(path).filter_map(|n| self.nodes[n as usize].key).last().unwrap_or(Location::START)
    }

    /// Keys written twice in one mapping, in document order.
    pub(crate) fn duplicates(&self) -> &[Duplicate] {
        &self.duplicates
    }

    /// Why indexing stopped early, if it did.
    pub(crate) fn stop(&self) -> Option<&IndexStop> {
        self.stop.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_values_and_sequence_items_are_located() {
        let text = "name: demo\nplant:\n  kind: grub\n  mass: 5.0\nq: [1, 2]\nitems:\n  - a: 1\n  - b: 2\n";
        let ix = PositionIndex::build(text);
        assert_eq!(ix.key("name"), Some(Location { line: 1, column: 1 }));
        assert_eq!(ix.value("name"), Some(Location { line: 1, column: 7 }));
        assert_eq!(ix.key("plant.mass"), Some(Location { line: 4, column: 3 }));
        assert_eq!(ix.value("plant.mass"), Some(Location { line: 4, column: 9 }));
        assert_eq!(ix.value("q.1"), Some(Location { line: 5, column: 8 }));
        assert_eq!(ix.key("items.1.b"), Some(Location { line: 8, column: 5 }));
        assert_eq!(ix.nearest_key("plant.missing.deeper"), Location { line: 2, column: 1 });
        assert_eq!(ix.nearest_key("items.1.b.c"), Location { line: 8, column: 5 });
        assert_eq!(ix.nearest_key("absent"), Location::START);
        assert_eq!(ix.value("q.2"), None);
        assert_eq!(ix.stop(), None);
        assert!(ix.duplicates().is_empty());
    }

    #[test]
    fn a_duplicate_key_is_found_where_it_is_written() {
        let ix = PositionIndex::build("name: a\nplant:\n  kind: grub\n  mass: 1\n  mass: 2\nname: b\n");
        assert_eq!(
            ix.duplicates(),
            [
                Duplicate {
                    path: "plant.mass".into(),
                    at: Location { line: 5, column: 3 },
                    first: Location { line: 4, column: 3 }
                },
                Duplicate { path: "name".into(), at: Location { line: 6, column: 1 }, first: Location::START },
            ]
        );
        // The first occurrence keeps the path; the same key in sibling mappings is no duplicate.
        assert_eq!(ix.key("plant.mass"), Some(Location { line: 4, column: 3 }));
        let ix = PositionIndex::build("- {a: 1}\n- {a: 2}\n- [{b: 1}, {b: 2, c: {b: 3}}]\n");
        assert!(ix.duplicates().is_empty(), "{:?}", ix.duplicates());
        assert_eq!(ix.key("2.1.c.b"), Some(Location { line: 3, column: 23 }));
    }

    #[test]
    fn nesting_past_the_limit_stops_the_pass_without_recursion() {
        let deep = "- ".repeat(30_000);
        let ix = PositionIndex::build(&deep);
        assert_eq!(ix.stop(), Some(&IndexStop::TooDeep(Location { line: 1, column: 2 * MAX_DEPTH + 1 })));
        let mut block = String::new();
        for i in 0..30_000 {
            block.push_str(&" ".repeat(i));
            block.push_str("-\n");
        }
        assert_eq!(PositionIndex::build(&block).stop(), Some(&IndexStop::TooDeep(Location { line: 65, column: 65 })));
        // The scanner's own limit (255 flow levels) comes first here, as the scanner reads ahead.
        let flow = "a: ".to_string() + &"[".repeat(100_000);
        assert_eq!(PositionIndex::build(&flow).stop(), Some(&IndexStop::TooDeep(Location { line: 1, column: 259 })));
        let ok = "a: ".to_string() + &"[".repeat(MAX_DEPTH - 1) + &"]".repeat(MAX_DEPTH - 1);
        assert_eq!(PositionIndex::build(&ok).stop(), None);
        assert_eq!(PositionIndex::build("a: [1, 2").stop(), Some(&IndexStop::Syntax));
    }

    #[test]
    fn offsets_become_lines_and_character_columns() {
        let text = "ab\nçd\u{fffd}x".as_bytes();
        assert_eq!(Location::of_offset(text, 0), Location::START);
        assert_eq!(Location::of_offset(text, 3), Location { line: 2, column: 1 });
        // `ç` is two bytes and one column.
        assert_eq!(Location::of_offset(text, 6), Location { line: 2, column: 3 });
    }
}
