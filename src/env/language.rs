//! CLEVR-Play's language goals: the 80 questions "is there a *S* sphere *R* the *A*
//! sphere?" about the five spheres, answered in Rust over whole batches of state rows.
//!
//! # The triples
//!
//! A goal is a [`Triple`] `(subject, relation, anchor)` of two different sphere colours
//! and a [`Relation`]; 5 subjects x 4 relations x 4 anchors (`anchor != subject`) = 80
//! triples. The colours are the spheres in the env's object order ([`Color::ALL`]: red,
//! blue, green, purple, cyan; sphere `i`'s centre is `qpos[2 + 2i]`, `qpos[3 + 2i]`, which
//! is also where it sits in a CLEVR-Play state row, `qpos` then `qvel`).
//!
//! Every form of a triple names the **subject first**, and the triple holds when the
//! subject lies in the relation to the anchor:
//!
//! | form | `(red, left, blue)` | |
//! |---|---|---|
//! | compact ([`Display`](std::fmt::Display), [`FromStr`]) | `red left-of blue` | `left-of`, `right-of`, `front-of`, `behind` |
//! | text ([`Triple::text`]) | `is there a red sphere left of the blue sphere?` | `left of`, `right of`, `in front of`, `behind` |
//! | index ([`Triple::index`]) | `16 * subject + 4 * relation + rank(anchor)` | `rank(anchor)`: the anchor's place among the four colours other than the subject |
//!
//! The index is stable: [`Triple::ALL`] lists the triples in index order, subject-major
//! (`ALL[0]` is `red left-of blue`, `ALL[79]` is `cyan behind purple`).
//!
//! # The predicate
//!
//! With `a` and `s` the `(x, y)` centres of the anchor and the subject sphere (metres),
//! `d = s - a` and the relation's unit direction `d_R` (right = +x, left = -x, front = +y,
//! behind = -y: the env's world frame, x east and y north, so in a top-down picture with
//! north up "front" is up):
//!
//! > `(subject, R, anchor)` holds iff `unit(d) . d_R > 0.6` and `|d| < 0.7`, both strict.
//!
//! In the brief's notation `(c1, R, c2)`, "c2 is R of c1", `c1` is the anchor and `c2` the
//! subject. The cone `unit(d) . d_R > 0.6` is 53.13 degrees either side of `d_R` (cos =
//! 0.6), so a pair can be both left-of and in-front-of (a diagonal); coincident centres
//! (`d = 0`) satisfy no relation, and neither does a non-finite coordinate.
//!
//! Consequences the tests check: `(s, left, a)` holds iff `(a, right, s)` does, and
//! `(s, front, a)` iff `(a, behind, s)` ([`Triple::converse`]); the evaluation below makes
//! them agree bit for bit, since `d` only changes sign.
//!
//! # How it is evaluated
//!
//! With `c = d . d_R` and `o` the other component of `d`, `unit(d) . d_R > 3/5` is
//! `5c > 3|d|`, i.e. `c > 0` and `16c^2 > 9o^2`, i.e. `4c > 3|o|`: no square root and no
//! division. Coordinates are widened to `f64`, where the difference of two `f32`
//! coordinates (of the arena's magnitudes, or zero) is exact and so is the cone test; the
//! distance test `dx^2 + dy^2 < 0.49` rounds at about 1e-16 relative, far below the `f32`
//! grid (6e-8 near 0.7). Note that no binary float is exactly 0.7: the largest `f32` below
//! it, 0.69999999, is within range, the next, 0.70000005, is not.
//!
//! # Batches
//!
//! [`masks`] gives every state row's [`TripleMask`] (an 80-bit set, bit `i` = triple `i`
//! holds), [`became_true`] the triples a step made true (`mask(after) & !mask(before)`),
//! and [`goal_rewards`] the goal reward of one triple per row: 0 if it holds, else -1, as
//! the env's position goals. Batches split over the current rayon pool or team like the env
//! kernels (see [`super::parallel`]) and allocate nothing.
//!
//! ```
//! use igoal::env::language::{self, Color, Relation, Triple};
//! let red_left_of_blue = Triple::new(Color::Red, Relation::Left, Color::Blue).unwrap();
//! assert_eq!(red_left_of_blue.to_string(), "red left-of blue");
//! assert_eq!(red_left_of_blue.text(), "is there a red sphere left of the blue sphere?");
//! assert_eq!("red left-of blue".parse::<Triple>().unwrap(), red_left_of_blue);
//! // A state row: player x, y, then the spheres' x, y (red, blue, green, purple, cyan),
//! // then the 12 velocities.
//! let mut row = [0.0f32; 24];
//! let spheres = [[-0.3, 0.0], [0.1, 0.05], [0.5, 0.5], [-0.5, 0.6], [0.0, -0.3]];
//! for (i, [x, y]) in spheres.into_iter().enumerate() {
//!     row[2 + 2 * i] = x;
//!     row[3 + 2 * i] = y;
//! }
//! let mask = language::row_mask(&row);
//! assert!(mask.contains(red_left_of_blue));
//! assert!(mask.contains(red_left_of_blue.converse())); // blue right-of red
//! let mut rewards = [1.0f32];
//! language::goal_rewards(&row, &[red_left_of_blue], &mut rewards);
//! assert_eq!(rewards, [0.0]);
//! ```

use std::fmt;
use std::ops::{BitAnd, BitOr, Not};
use std::str::FromStr;

use super::clevr_play::{NUM_OBJECTS, STATE_LEN};
use super::parallel::for_each_row_chunk;
use crate::config_enum::{ConfigName, config_enum};
use crate::error::{Error, Result};

/// Sphere colours.
pub const NUM_COLORS: usize = NUM_OBJECTS;
/// Relations.
pub const NUM_RELATIONS: usize = 4;
/// Triples: subject x relation x anchor, anchor != subject.
pub const NUM_TRIPLES: usize = NUM_COLORS * NUM_RELATIONS * (NUM_COLORS - 1);
/// The cone: `unit(d) . d_R` must exceed this (3/5).
pub const MIN_COSINE: f64 = 0.6;
/// The subject's centre must be closer than this to the anchor's, metres (evaluated as
/// `dx^2 + dy^2 < 0.49`).
pub const MAX_DISTANCE: f64 = 0.7;
/// Where sphere 0's x sits in a `qpos` array or a state row; sphere `i`'s x, y are at
/// `SPHERE_OFFSET + 2i`, `SPHERE_OFFSET + 2i + 1`.
pub const SPHERE_OFFSET: usize = 2;

/// The `(x, y)` centres of the five spheres, in [`Color::ALL`] order, metres.
pub type Spheres = [[f64; 2]; NUM_COLORS];

// ---------------------------------------------------------------------------------------
// Colours and relations
// ---------------------------------------------------------------------------------------

config_enum! {
    /// A sphere, named by its colour, in the env's object order.
    #[names = "lowercase"]
    #[derive(Hash, PartialOrd, Ord)]
    #[strum(ascii_case_insensitive)]
    pub enum Color {
        Red,
        Blue,
        Green,
        Purple,
        Cyan,
    }
}

impl ConfigName for Color {
    const PARAMETER: &'static str = "sphere colour";
}

impl Color {
    /// In the env's object order (sphere 0 is red).
    pub const ALL: [Color; NUM_COLORS] = [
        Color::Red,
        Color::Blue,
        Color::Green,
        Color::Purple,
        Color::Cyan,
    ];

    /// The sphere's index in the env's object order.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The colour of sphere `index`.
    pub fn from_index(index: usize) -> Option<Color> {
        Color::ALL.get(index).copied()
    }

    /// The sphere's colour in the scene (`kernels/scene.xml`), sRGB.
    pub const fn rgb(self) -> [u8; 3] {
        match self {
            Color::Red => [222, 41, 41],
            Color::Blue => [41, 77, 222],
            Color::Green => [28, 158, 51],
            Color::Purple => [128, 41, 191],
            Color::Cyan => [41, 209, 209],
        }
    }

    /// Where the sphere's x sits in a `qpos` array or a state row (y follows).
    pub const fn offset(self) -> usize {
        SPHERE_OFFSET + 2 * self.index()
    }
}

config_enum! {
    /// Where the subject lies as seen from the anchor; named in the compact form
    /// (`left-of`, `right-of`, `front-of`, `behind`).
    #[names = "kebab-case"]
    #[derive(Hash, PartialOrd, Ord)]
    #[strum(ascii_case_insensitive)]
    pub enum Relation {
        /// Direction -x.
        #[strum(serialize = "left-of")]
        Left,
        /// Direction +x.
        #[strum(serialize = "right-of")]
        Right,
        /// Direction +y.
        #[strum(serialize = "front-of")]
        Front,
        /// Direction -y.
        Behind,
    }
}

impl ConfigName for Relation {
    const PARAMETER: &'static str = "relation";
}

impl Relation {
    /// In index order.
    pub const ALL: [Relation; NUM_RELATIONS] = [
        Relation::Left,
        Relation::Right,
        Relation::Front,
        Relation::Behind,
    ];

    pub const fn index(self) -> usize {
        self as usize
    }

    /// The unit direction `d_R`, `(x, y)`.
    pub const fn direction(self) -> [f64; 2] {
        match self {
            Relation::Left => [-1.0, 0.0],
            Relation::Right => [1.0, 0.0],
            Relation::Front => [0.0, 1.0],
            Relation::Behind => [0.0, -1.0],
        }
    }

    /// The opposite relation: the anchor is `R.converse()` of the subject iff the subject
    /// is `R` of the anchor.
    pub const fn converse(self) -> Relation {
        match self {
            Relation::Left => Relation::Right,
            Relation::Right => Relation::Left,
            Relation::Front => Relation::Behind,
            Relation::Behind => Relation::Front,
        }
    }

    /// The words of the text form: `left of`, `right of`, `in front of`, `behind`.
    pub const fn words(self) -> &'static str {
        match self {
            Relation::Left => "left of",
            Relation::Right => "right of",
            Relation::Front => "in front of",
            Relation::Behind => "behind",
        }
    }
}

// ---------------------------------------------------------------------------------------
// Triples
// ---------------------------------------------------------------------------------------

/// "The `subject` sphere is `relation` the `anchor` sphere", `subject != anchor`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Triple {
    subject: Color,
    relation: Relation,
    anchor: Color,
}

impl Triple {
    /// Every triple, in index order.
    pub const ALL: [Triple; NUM_TRIPLES] = {
        let mut all = [Triple {
            subject: Color::Red,
            relation: Relation::Left,
            anchor: Color::Blue,
        }; NUM_TRIPLES];
        let mut index = 0;
        while index < NUM_TRIPLES {
            let subject = Color::ALL[index / 16];
            let rank = index % 4;
            let anchor = Color::ALL[if rank < subject.index() {
                rank
            } else {
                rank + 1
            }];
            all[index] = Triple {
                subject,
                relation: Relation::ALL[index / 4 % 4],
                anchor,
            };
            index += 1;
        }
        all
    };

    /// The triple, in reading order; `None` when `subject == anchor`.
    pub const fn new(subject: Color, relation: Relation, anchor: Color) -> Option<Triple> {
        if subject as usize == anchor as usize {
            return None;
        }
        Some(Triple {
            subject,
            relation,
            anchor,
        })
    }

    pub const fn subject(self) -> Color {
        self.subject
    }

    pub const fn relation(self) -> Relation {
        self.relation
    }

    pub const fn anchor(self) -> Color {
        self.anchor
    }

    /// The stable index in `0..80`: `16 * subject + 4 * relation + rank(anchor)`.
    pub const fn index(self) -> usize {
        let (subject, anchor) = (self.subject.index(), self.anchor.index());
        let rank = if anchor < subject { anchor } else { anchor - 1 };
        16 * subject + 4 * self.relation.index() + rank
    }

    /// The triple of index `index`, `None` unless `index < 80`.
    pub fn from_index(index: usize) -> Option<Triple> {
        Triple::ALL.get(index).copied()
    }

    /// The question: `is there a red sphere left of the blue sphere?` (subject first).
    pub fn text(self) -> String {
        format!(
            "is there a {} sphere {} the {} sphere?",
            self.subject,
            self.relation.words(),
            self.anchor
        )
    }

    /// The triple whose [`text`](Self::text) is `text` (ASCII case and surrounding white
    /// space ignored).
    pub fn from_text(text: &str) -> Option<Triple> {
        let text = text.trim();
        Triple::ALL
            .into_iter()
            .find(|triple| triple.text().eq_ignore_ascii_case(text))
    }

    /// The same fact with the spheres swapped: `(anchor, R.converse(), subject)`.
    pub const fn converse(self) -> Triple {
        Triple {
            subject: self.anchor,
            relation: self.relation.converse(),
            anchor: self.subject,
        }
    }

    /// Its bit in a [`TripleMask`].
    pub const fn bit(self) -> TripleMask {
        TripleMask(1 << self.index())
    }

    /// Whether it holds for the spheres at `spheres`.
    pub fn holds(self, spheres: &Spheres) -> bool {
        let (subject, anchor) = (spheres[self.subject.index()], spheres[self.anchor.index()]);
        let bits = pair_relations(subject[0] - anchor[0], subject[1] - anchor[1]);
        bits & (1 << self.relation.index()) != 0
    }

    /// Whether it holds in a CLEVR-Play state row (or any slice whose sphere centres sit
    /// where a `qpos` array has them; see [`SPHERE_OFFSET`]).
    pub fn holds_in_row(self, row: &[f32]) -> bool {
        let (s, a) = (self.subject.offset(), self.anchor.offset());
        let dx = row[s] as f64 - row[a] as f64;
        let dy = row[s + 1] as f64 - row[a + 1] as f64;
        pair_relations(dx, dy) & (1 << self.relation.index()) != 0
    }
}

impl fmt::Display for Triple {
    /// The compact form, `red left-of blue`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {} {}", self.subject, self.relation, self.anchor)
    }
}

impl FromStr for Triple {
    type Err = Error;
    /// The compact form (`red left-of blue`), the text form, or an index `0..80`.
    fn from_str(text: &str) -> Result<Self> {
        let bad = |why: String| Error::parameter("language goal", format!("`{text}`: {why}"));
        if let Ok(index) = text.trim().parse::<usize>() {
            return Triple::from_index(index)
                .ok_or_else(|| bad(format!("index {index} is not below {NUM_TRIPLES}")));
        }
        if let Some(triple) = Triple::from_text(text) {
            return Ok(triple);
        }
        let words: Vec<&str> = text.split_whitespace().collect();
        let [subject, relation, anchor] = words[..] else {
            return Err(bad(
                "write `SUBJECT RELATION ANCHOR` (e.g. `red left-of blue`; relations \
                 left-of, right-of, front-of, behind), the question text, or an index 0..80"
                    .into(),
            ));
        };
        let named = |error: Error| bad(error.to_string());
        let subject = subject.parse().map_err(named)?;
        let (relation, anchor) = (
            relation.parse().map_err(named)?,
            anchor.parse().map_err(named)?,
        );
        Triple::new(subject, relation, anchor)
            .ok_or_else(|| bad("a sphere is not in a relation to itself".into()))
    }
}

// ---------------------------------------------------------------------------------------
// Masks
// ---------------------------------------------------------------------------------------

/// A set of triples: bit `i` is [`Triple::ALL`]`[i]`; bits 80.. are always clear.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct TripleMask(pub u128);

impl TripleMask {
    pub const EMPTY: TripleMask = TripleMask(0);
    /// All 80 triples.
    pub const FULL: TripleMask = TripleMask((1 << NUM_TRIPLES) - 1);

    pub const fn contains(self, triple: Triple) -> bool {
        self.0 & triple.bit().0 != 0
    }

    pub fn insert(&mut self, triple: Triple) {
        self.0 |= triple.bit().0;
    }

    /// How many triples it holds.
    pub const fn len(self) -> usize {
        self.0.count_ones() as usize
    }

    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// The triples in `after` that are not in `before`.
    pub const fn became_true(before: TripleMask, after: TripleMask) -> TripleMask {
        TripleMask(after.0 & !before.0)
    }

    /// Low and high 64 bits (e.g. two `uint64` columns for numpy).
    pub const fn words(self) -> [u64; 2] {
        [self.0 as u64, (self.0 >> 64) as u64]
    }

    /// The mask of [`words`](Self::words); bits 80.. are dropped.
    pub const fn from_words(words: [u64; 2]) -> TripleMask {
        TripleMask((words[0] as u128 | (words[1] as u128) << 64) & TripleMask::FULL.0)
    }

    /// The triples it holds, in index order.
    pub fn iter(self) -> impl Iterator<Item = Triple> {
        Triple::ALL
            .into_iter()
            .filter(move |&triple| self.contains(triple))
    }
}

impl BitAnd for TripleMask {
    type Output = TripleMask;
    fn bitand(self, other: TripleMask) -> TripleMask {
        TripleMask(self.0 & other.0)
    }
}

impl BitOr for TripleMask {
    type Output = TripleMask;
    fn bitor(self, other: TripleMask) -> TripleMask {
        TripleMask(self.0 | other.0)
    }
}

impl Not for TripleMask {
    type Output = TripleMask;
    /// The complement within the 80 triples.
    fn not(self) -> TripleMask {
        TripleMask(!self.0 & TripleMask::FULL.0)
    }
}

impl FromIterator<Triple> for TripleMask {
    fn from_iter<I: IntoIterator<Item = Triple>>(triples: I) -> Self {
        let mut mask = TripleMask::EMPTY;
        for triple in triples {
            mask.insert(triple);
        }
        mask
    }
}

// ---------------------------------------------------------------------------------------
// Evaluation
// ---------------------------------------------------------------------------------------

/// Which relations the subject at `anchor + (dx, dy)` has to the anchor: bit
/// `Relation::index()`. See the module doc for why `4c > 3|o|` is the cone.
#[inline(always)]
fn pair_relations(dx: f64, dy: f64) -> u32 {
    // The literal 0.49 (the f64 nearest it), not MAX_DISTANCE * MAX_DISTANCE: that rounds
    // to the f64 below 0.49, which would put 0.7f64 (itself below 0.7) out of range. A NaN
    // is not near.
    let near = dx * dx + dy * dy < 0.49;
    if !near {
        return 0;
    }
    let (x4, y4, x3, y3) = (4.0 * dx, 4.0 * dy, 3.0 * dx.abs(), 3.0 * dy.abs());
    (-x4 > y3) as u32 | ((x4 > y3) as u32) << 1 | ((y4 > x3) as u32) << 2 | ((-y4 > x3) as u32) << 3
}

/// `Relation::index()` bits of a pair with the roles swapped (left <-> right, front <->
/// behind): the converse.
#[inline(always)]
fn converse_bits(bits: u32) -> u32 {
    (bits & 0b0101) << 1 | (bits & 0b1010) >> 1
}

/// Spreads relation bits (bit `r`) to their places in a mask of the triples of one
/// (subject, anchor) pair, whose relation `r` is 4 places after relation `r - 1`.
#[inline(always)]
fn spread(bits: u32) -> u128 {
    let bits = bits as u128;
    (bits & 1) | (bits & 2) << 3 | (bits & 4) << 6 | (bits & 8) << 9
}

/// The index of `(subject, Left, anchor)`; relation `r` is `4r` more.
const fn base(subject: usize, anchor: usize) -> u32 {
    (16 * subject + if anchor < subject { anchor } else { anchor - 1 }) as u32
}

/// Every triple that holds for the spheres at `spheres`.
pub fn mask(spheres: &Spheres) -> TripleMask {
    let mut bits = 0u128;
    for i in 0..NUM_COLORS {
        for j in i + 1..NUM_COLORS {
            // Sphere j as the subject, i as the anchor, and the converse from the same d.
            let relations =
                pair_relations(spheres[j][0] - spheres[i][0], spheres[j][1] - spheres[i][1]);
            bits |= spread(relations) << base(j, i);
            bits |= spread(converse_bits(relations)) << base(i, j);
        }
    }
    TripleMask(bits)
}

/// The sphere centres of a CLEVR-Play state row (or a `qpos` row of at least 12 values).
pub fn spheres_of_row<T: Copy + Into<f64>>(row: &[T]) -> Spheres {
    std::array::from_fn(|i| {
        let x = SPHERE_OFFSET + 2 * i;
        [row[x].into(), row[x + 1].into()]
    })
}

/// Every triple that holds in a CLEVR-Play state row.
pub fn row_mask(row: &[f32]) -> TripleMask {
    mask(&spheres_of_row(row))
}

/// Panics unless `states` is `rows` state rows.
fn check_rows(states: &[f32], rows: usize, what: &str) {
    assert_eq!(
        states.len(),
        rows * STATE_LEN,
        "{what}: {rows} rows of {STATE_LEN} expected, got {} values",
        states.len()
    );
}

/// The [`TripleMask`] of every state row of `states` (`out.len()` rows of
/// [`STATE_LEN`]).
///
/// # Panics
///
/// If `states.len() != out.len() * STATE_LEN`.
pub fn masks(states: &[f32], out: &mut [TripleMask]) {
    check_rows(states, out.len(), "language::masks states");
    for_each_row_chunk(out, 1, &|rows, first| {
        let states = &states[first * STATE_LEN..];
        for (mask, row) in rows.iter_mut().zip(states.chunks_exact(STATE_LEN)) {
            *mask = row_mask(row);
        }
    });
}

/// Per row pair, the triples that hold in `after` but not in `before` (a step's
/// transitions: `before` the states it started from, `after` those it ended in).
///
/// # Panics
///
/// If `before` or `after` is not `out.len()` state rows.
pub fn became_true(before: &[f32], after: &[f32], out: &mut [TripleMask]) {
    check_rows(before, out.len(), "language::became_true before");
    check_rows(after, out.len(), "language::became_true after");
    for_each_row_chunk(out, 1, &|rows, first| {
        let rows_before = before[first * STATE_LEN..].chunks_exact(STATE_LEN);
        let rows_after = after[first * STATE_LEN..].chunks_exact(STATE_LEN);
        for ((mask, b), a) in rows.iter_mut().zip(rows_before).zip(rows_after) {
            *mask = TripleMask::became_true(row_mask(b), row_mask(a));
        }
    });
}

/// The goal reward of `goals[i]` in state row `i`: 0 if it holds, else -1.
///
/// # Panics
///
/// If `states` is not `out.len()` state rows or `goals.len() != out.len()`.
pub fn goal_rewards(states: &[f32], goals: &[Triple], out: &mut [f32]) {
    check_rows(states, out.len(), "language::goal_rewards states");
    assert_eq!(goals.len(), out.len(), "language::goal_rewards goals");
    for_each_row_chunk(out, 1, &|rows, first| {
        let states = states[first * STATE_LEN..].chunks_exact(STATE_LEN);
        for ((reward, row), goal) in rows.iter_mut().zip(states).zip(&goals[first..]) {
            *reward = if goal.holds_in_row(row) { 0.0 } else { -1.0 };
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::StreamKey;

    /// The contract as written: unit vector, dot product, Euclidean norm.
    fn reference(triple: Triple, spheres: &Spheres) -> bool {
        let (s, a) = (
            spheres[triple.subject().index()],
            spheres[triple.anchor().index()],
        );
        let d = [s[0] - a[0], s[1] - a[1]];
        let norm = d[0].hypot(d[1]);
        if norm == 0.0 {
            return false;
        }
        let dir = triple.relation().direction();
        (d[0] * dir[0] + d[1] * dir[1]) / norm > 0.6 && norm < 0.7
    }

    /// Red as the anchor at the origin, blue as the subject at `(x, y)`, the others far
    /// apart out of range.
    fn pair(x: f64, y: f64) -> Spheres {
        [[0.0, 0.0], [x, y], [5.0, 5.0], [-5.0, 5.0], [5.0, -5.0]]
    }

    fn blue_of_red(relation: Relation) -> Triple {
        Triple::new(Color::Blue, relation, Color::Red).unwrap()
    }

    /// Uniform scenes over a box a bit larger than the arena, all centres independent (so
    /// spheres may overlap: the predicate does not care).
    fn random_scene(key: StreamKey, scene: u64) -> Spheres {
        let draw = |k: u64| key.draw_f64(scene * 16 + k);
        std::array::from_fn(|i| {
            [
                -0.7 + 1.4 * draw(2 * i as u64),
                -0.4 + 1.2 * draw(2 * i as u64 + 1),
            ]
        })
    }

    #[test]
    fn the_80_triples_are_enumerated_once_in_index_order() {
        let mut seen = std::collections::HashSet::new();
        for (index, triple) in Triple::ALL.into_iter().enumerate() {
            assert_ne!(triple.subject(), triple.anchor());
            assert_eq!(triple.index(), index, "{triple}");
            assert_eq!(Triple::from_index(index), Some(triple));
            assert!(seen.insert(triple), "{triple} twice");
        }
        assert_eq!(seen.len(), 80);
        for subject in Color::ALL {
            for relation in Relation::ALL {
                for anchor in Color::ALL {
                    let triple = Triple::new(subject, relation, anchor);
                    assert_eq!(triple.is_some(), subject != anchor);
                    if let Some(triple) = triple {
                        assert!(seen.contains(&triple));
                    }
                }
            }
        }
        assert_eq!(Triple::from_index(80), None);
        assert_eq!(Triple::ALL[0].to_string(), "red left-of blue");
        assert_eq!(Triple::ALL[79].to_string(), "cyan behind purple");
    }

    #[test]
    fn index_triple_and_text_round_trip() {
        let mut texts = std::collections::HashSet::new();
        for triple in Triple::ALL {
            let compact = triple.to_string();
            let text = triple.text();
            assert!(texts.insert(text.clone()), "{text} twice");
            assert_eq!(compact.parse::<Triple>().unwrap(), triple, "{compact}");
            assert_eq!(text.parse::<Triple>().unwrap(), triple, "{text}");
            assert_eq!(Triple::from_text(&text.to_uppercase()), Some(triple));
            assert_eq!(
                triple.index().to_string().parse::<Triple>().unwrap(),
                triple
            );
            assert_eq!(triple.converse().converse(), triple);
        }
        assert_eq!(
            Triple::new(Color::Purple, Relation::Front, Color::Cyan)
                .unwrap()
                .text(),
            "is there a purple sphere in front of the cyan sphere?"
        );
        for bad in [
            "red left-of red",
            "red above blue",
            "pink left-of blue",
            "red left-of",
            "80",
            "is there a red sphere left of the red sphere?",
        ] {
            assert!(bad.parse::<Triple>().is_err(), "{bad}");
        }
    }

    #[test]
    fn the_cone_boundary_is_strict() {
        // d = (3/8, 1/2): unit(d) . (+x) = 0.6 exactly (|d| = 5/8), and 0.8 along +y.
        let edge = pair(0.375, 0.5);
        assert!(!blue_of_red(Relation::Right).holds(&edge));
        assert!(blue_of_red(Relation::Front).holds(&edge));
        assert!(!blue_of_red(Relation::Left).holds(&edge));
        assert!(!blue_of_red(Relation::Behind).holds(&edge));
        // Slightly inside the cone: a hair more x.
        let inside = pair(0.375 + 1e-9, 0.5);
        assert!(blue_of_red(Relation::Right).holds(&inside));
        assert!(blue_of_red(Relation::Front).holds(&inside));
        // The same in every direction: on the edge false, a hair towards d_R true.
        for (relation, d) in [
            (Relation::Left, [-0.375, -0.5]),
            (Relation::Front, [0.5, 0.375]),
            (Relation::Behind, [-0.5, -0.375]),
        ] {
            let triple = blue_of_red(relation);
            assert!(!triple.holds(&pair(d[0], d[1])), "{triple}");
            let [ux, uy] = relation.direction();
            assert!(
                triple.holds(&pair(d[0] + 1e-9 * ux, d[1] + 1e-9 * uy)),
                "{triple}"
            );
        }
        // And in an f32 row: the next f32 after 0.375 is inside.
        let mut row = [0.0f32; STATE_LEN];
        row[Color::Blue.offset()] = 0.375;
        row[Color::Blue.offset() + 1] = 0.5;
        assert!(!blue_of_red(Relation::Right).holds_in_row(&row));
        row[Color::Blue.offset()] = f32::from_bits(0.375f32.to_bits() + 1);
        assert!(blue_of_red(Relation::Right).holds_in_row(&row));
        assert!(row_mask(&row).contains(blue_of_red(Relation::Right)));
    }

    #[test]
    fn the_distance_boundary_is_strict() {
        // No binary float is 0.7: the f32 just below it is in range, the next is not.
        let below = 0.7f32;
        let above = f32::from_bits(below.to_bits() + 1);
        assert!((below as f64) < 0.7 && (above as f64) > 0.7);
        let mut row = [0.0f32; STATE_LEN];
        for (i, [x, y]) in pair(0.0, 0.0).into_iter().enumerate() {
            row[2 + 2 * i] = x as f32;
            row[3 + 2 * i] = y as f32;
        }
        let right = blue_of_red(Relation::Right);
        let blue = Color::Blue.offset();
        row[blue] = below;
        assert!(right.holds_in_row(&row));
        row[blue] = above;
        assert!(!right.holds_in_row(&row));
        // In f64 likewise, also away from an axis: |(0.42, 0.56)| = 0.7 in decimal.
        assert!(right.holds(&pair(0.7, 0.0)));
        assert!(!right.holds(&pair(0.7 + 1e-15, 0.0)));
        let diagonal = blue_of_red(Relation::Front);
        assert!(diagonal.holds(&pair(0.42 * (1.0 - 1e-12), 0.56 * (1.0 - 1e-12))));
        assert!(!diagonal.holds(&pair(0.42 * (1.0 + 1e-12), 0.56 * (1.0 + 1e-12))));
        // Coincident centres and non-finite coordinates satisfy nothing.
        assert!(mask(&[[0.1, 0.1]; 5]).is_empty());
        assert!(mask(&pair(f64::NAN, 0.1)).is_empty());
    }

    #[test]
    fn converse_relations_agree_over_random_scenes() {
        let key = StreamKey::new(&[11, 0x1A96]);
        let mut held = 0;
        for scene in 0..5000 {
            let spheres = random_scene(key, scene);
            let mask = mask(&spheres);
            for triple in Triple::ALL {
                assert_eq!(
                    triple.holds(&spheres),
                    triple.converse().holds(&spheres),
                    "{triple} in {spheres:?}"
                );
                assert_eq!(mask.contains(triple), mask.contains(triple.converse()));
            }
            held += mask.len();
        }
        // Not vacuous: on average a few relations hold per scene.
        assert!(held > 5000 * 4, "{held}");
    }

    #[test]
    fn masks_match_the_reference_over_random_scenes() {
        let key = StreamKey::new(&[12, 0x1A96]);
        let mut counts = [0usize; NUM_TRIPLES];
        for scene in 0..20_000 {
            let spheres = random_scene(key, scene);
            let mask = mask(&spheres);
            for triple in Triple::ALL {
                let expected = reference(triple, &spheres);
                assert_eq!(mask.contains(triple), expected, "{triple} in {spheres:?}");
                assert_eq!(triple.holds(&spheres), expected);
                counts[triple.index()] += expected as usize;
            }
        }
        assert!(counts.iter().all(|&count| count > 100), "{counts:?}");
    }

    #[test]
    fn masks_match_exact_arithmetic_on_a_grid() {
        // Centres on a 1/16 m grid hit the cone's edge (3:4 offsets) and exact distances
        // often; the reference is the contract in integers: c > 0, 25c^2 > 9|d|^2 (unit(d)
        // . d_R > 3/5) and 100|d|^2 < 49 * 16^2 (|d| < 7/10).
        let key = StreamKey::new(&[13, 0x1A96]);
        let mut boundary = 0;
        for scene in 0..20_000u64 {
            let grid: [[i64; 2]; 5] = std::array::from_fn(|i| {
                let draw = |k: u64| key.draw(scene * 16 + k) % 24;
                [
                    draw(2 * i as u64) as i64 - 12,
                    draw(2 * i as u64 + 1) as i64 - 8,
                ]
            });
            let spheres = grid.map(|[x, y]| [x as f64 / 16.0, y as f64 / 16.0]);
            let mask = mask(&spheres);
            for triple in Triple::ALL {
                let (s, a) = (
                    grid[triple.subject().index()],
                    grid[triple.anchor().index()],
                );
                let d = [s[0] - a[0], s[1] - a[1]];
                let dir = triple.relation().direction();
                let c = d[0] * dir[0] as i64 + d[1] * dir[1] as i64;
                let norm_sq = d[0] * d[0] + d[1] * d[1];
                boundary += (25 * c * c == 9 * norm_sq && c > 0) as usize;
                let expected = c > 0 && 25 * c * c > 9 * norm_sq && 100 * norm_sq < 49 * 256;
                assert_eq!(mask.contains(triple), expected, "{triple} in {grid:?}");
            }
        }
        assert!(boundary > 1000, "{boundary}");
    }

    #[test]
    fn batches_match_rows_and_rewards_follow_the_mask() {
        let key = StreamKey::new(&[14, 0x1A96]);
        let n = 3000;
        let mut before = vec![0.0f32; n * STATE_LEN];
        let mut after = vec![0.0f32; n * STATE_LEN];
        for (index, (b, a)) in before
            .chunks_exact_mut(STATE_LEN)
            .zip(after.chunks_exact_mut(STATE_LEN))
            .enumerate()
        {
            for (row, scene) in [(b, 2 * index), (a, 2 * index + 1)] {
                for (i, [x, y]) in random_scene(key, scene as u64).into_iter().enumerate() {
                    row[2 + 2 * i] = x as f32;
                    row[3 + 2 * i] = y as f32;
                }
                // Player and velocities are not spheres: noise there changes nothing.
                row[0] = index as f32;
                row[12..].fill(-3.0);
            }
        }
        let mut masks_before = vec![TripleMask::EMPTY; n];
        let mut masks_after = vec![TripleMask::EMPTY; n];
        let mut new = vec![TripleMask::FULL; n];
        masks(&before, &mut masks_before);
        masks(&after, &mut masks_after);
        became_true(&before, &after, &mut new);
        let goals: Vec<Triple> = (0..n).map(|i| Triple::ALL[i % NUM_TRIPLES]).collect();
        let mut rewards = vec![1.0f32; n];
        goal_rewards(&after, &goals, &mut rewards);
        for i in 0..n {
            let row = &after[i * STATE_LEN..(i + 1) * STATE_LEN];
            let spheres = spheres_of_row(row);
            assert_eq!(masks_after[i], mask(&spheres));
            for triple in Triple::ALL {
                assert_eq!(masks_after[i].contains(triple), reference(triple, &spheres));
                assert_eq!(triple.holds_in_row(row), masks_after[i].contains(triple));
            }
            assert_eq!(new[i], masks_after[i] & !masks_before[i]);
            assert_eq!(new[i].0 & !TripleMask::FULL.0, 0);
            let expected = if masks_after[i].contains(goals[i]) {
                0.0
            } else {
                -1.0
            };
            assert_eq!(rewards[i], expected);
        }
        assert!(new.iter().any(|mask| !mask.is_empty()));
        assert!(rewards.contains(&0.0) && rewards.contains(&-1.0));
    }

    #[test]
    fn mask_sets_words_and_iteration() {
        let a = Triple::ALL[3];
        let b = Triple::ALL[77];
        let mask: TripleMask = [a, b].into_iter().collect();
        assert_eq!(mask.len(), 2);
        assert_eq!(mask.iter().collect::<Vec<_>>(), vec![a, b]);
        assert_eq!(TripleMask::from_words(mask.words()), mask);
        assert_eq!((!mask).len(), 78);
        assert_eq!(!TripleMask::FULL, TripleMask::EMPTY);
        assert_eq!(TripleMask::became_true(mask, TripleMask::FULL).len(), 78);
        assert_eq!(TripleMask::from_words([u64::MAX; 2]), TripleMask::FULL);
        assert_eq!(Color::Cyan.offset(), 10);
        assert_eq!("Purple".parse::<Color>().unwrap(), Color::Purple);
    }
}
