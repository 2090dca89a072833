//! Seeded mutations of a URDF's text for the fuzz tests: deleted elements
//! and attributes, swapped numbers, NaN, infinities and huge values, renamed
//! links, changed joint types, truncation. Shared by the crate's fuzz test
//! and the workspace's `tests/robot_urdf_fuzz.rs` (by path).
#![allow(dead_code)]

/// SplitMix64: seeded numbers without a dependency.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
}

/// Byte spans of the numbers inside attribute values.
fn numbers(text: &str) -> Vec<(usize, usize)> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let mut in_value = false;
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        if c == b'"' {
            in_value = !in_value;
            i += 1;
            continue;
        }
        if in_value && (c.is_ascii_digit() || c == b'-' || c == b'.') {
            let s = i;
            while i < b.len()
                && (b[i].is_ascii_alphanumeric() || b[i] == b'-' || b[i] == b'.' || b[i] == b'+')
            {
                i += 1;
            }
            if text[s..i].parse::<f64>().is_ok() {
                out.push((s, i));
            }
            continue;
        }
        i += 1;
    }
    out
}

/// Start offsets of `<tag` occurrences.
fn tags(text: &str, tag: &str) -> Vec<usize> {
    let pat = format!("<{tag}");
    text.match_indices(&pat)
        .map(|(i, _)| i)
        .filter(|&i| {
            text[i + pat.len()..]
                .chars()
                .next()
                .is_some_and(|c| c.is_whitespace() || c == '>' || c == '/')
        })
        .collect()
}

/// The element starting at `start` (self-closing or up to its `</tag>`).
fn element_end(text: &str, start: usize, tag: &str) -> usize {
    let open_end = text[start..]
        .find('>')
        .map_or(text.len(), |e| start + e + 1);
    if text[..open_end].ends_with("/>") {
        return open_end;
    }
    let close = format!("</{tag}>");
    text[open_end..]
        .find(&close)
        .map_or(open_end, |e| open_end + e + close.len())
}

const ELEMENTS: [&str; 12] = [
    "mass", "inertia", "inertial", "origin", "axis", "limit", "parent", "child", "link", "joint",
    "mimic", "dynamics",
];
const ATTRIBUTES: [&str; 10] = [
    "name=", "xyz=", "rpy=", "value=", "ixx=", "izz=", "lower=", "upper=", "type=", "link=",
];
const BAD_NUMBERS: [&str; 12] = [
    "NaN", "nan", "inf", "-inf", "1e300", "-1e300", "1e308", "0", "-1", "1e-300", "3e38", "x",
];
const TYPES: [&str; 8] = [
    "fixed",
    "floating",
    "planar",
    "hinge",
    "continuous",
    "prismatic",
    "revolute",
    "",
];

/// One mutation of `text`, and what it was.
pub fn mutate_once(text: &str, rng: &mut Rng) -> (String, String) {
    match rng.below(8) {
        0 => {
            let tag = ELEMENTS[rng.below(ELEMENTS.len())];
            let at = tags(text, tag);
            if at.is_empty() {
                return (text.to_string(), format!("no <{tag}> to delete"));
            }
            let s = at[rng.below(at.len())];
            let e = element_end(text, s, tag);
            (
                format!("{}{}", &text[..s], &text[e..]),
                format!("deleted a <{tag}>"),
            )
        }
        1 | 2 => {
            let nums = numbers(text);
            if nums.len() < 2 {
                return (text.to_string(), "too few numbers".into());
            }
            let (a, b) = (nums[rng.below(nums.len())], nums[rng.below(nums.len())]);
            let (a, b) = if a.0 <= b.0 { (a, b) } else { (b, a) };
            if a == b {
                return (text.to_string(), "swapped a number with itself".into());
            }
            let out = format!(
                "{}{}{}{}{}",
                &text[..a.0],
                &text[b.0..b.1],
                &text[a.1..b.0],
                &text[a.0..a.1],
                &text[b.1..]
            );
            (
                out,
                format!("swapped {} and {}", &text[a.0..a.1], &text[b.0..b.1]),
            )
        }
        3 | 4 => {
            let nums = numbers(text);
            if nums.is_empty() {
                return (text.to_string(), "no numbers".into());
            }
            let (s, e) = nums[rng.below(nums.len())];
            let bad = BAD_NUMBERS[rng.below(BAD_NUMBERS.len())];
            (
                format!("{}{bad}{}", &text[..s], &text[e..]),
                format!("{} became {bad}", &text[s..e]),
            )
        }
        5 => {
            let attr = ATTRIBUTES[rng.below(ATTRIBUTES.len())];
            let at: Vec<usize> = text.match_indices(attr).map(|(i, _)| i).collect();
            if at.is_empty() {
                return (text.to_string(), format!("no {attr}"));
            }
            let s = at[rng.below(at.len())];
            let v0 = s + attr.len();
            let end = text[v0 + 1..]
                .find('"')
                .map_or(text.len(), |e| v0 + 1 + e + 1);
            (
                format!("{}{}", &text[..s], &text[end..]),
                format!("deleted a {attr}"),
            )
        }
        6 => {
            let at: Vec<usize> = text.match_indices("type=\"").map(|(i, _)| i).collect();
            if at.is_empty() {
                return (text.to_string(), "no type".into());
            }
            let s = at[rng.below(at.len())] + "type=\"".len();
            let e = text[s..].find('"').map_or(text.len(), |x| s + x);
            let t = TYPES[rng.below(TYPES.len())];
            (
                format!("{}{t}{}", &text[..s], &text[e..]),
                format!("a joint type became '{t}'"),
            )
        }
        _ => {
            // Truncate at a character boundary.
            let mut cut = rng.below(text.len());
            while !text.is_char_boundary(cut) {
                cut -= 1;
            }
            (text[..cut].to_string(), format!("truncated at byte {cut}"))
        }
    }
}

/// One to three mutations.
pub fn mutate(text: &str, rng: &mut Rng) -> (String, Vec<String>) {
    let mut t = text.to_string();
    let mut what = Vec::new();
    for _ in 0..1 + rng.below(3) {
        let (n, w) = mutate_once(&t, rng);
        t = n;
        what.push(w);
    }
    (t, what)
}

/// The words one of which every refusal must contain: the element it is
/// about (a link, a joint, the tool, the base), or the document as a whole.
pub const NAMES_AN_ELEMENT: [&str; 8] = [
    "link '",
    "joint '",
    "joint [",
    "the document",
    "tool link",
    "base link",
    "links have no parent",
    "two links are named",
];
