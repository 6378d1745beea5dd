//! ALFRED's action-by-action F1 (`models/utils/metric.py`, from SQuAD):
//! lower-case, punctuation removed, articles removed, bag of tokens.

use std::collections::HashMap;

/// Python's `string.punctuation`.
const PUNCTUATION: &str = "!\"#$%&'()*+,-./:;<=>?@[\\]^_`{|}~";

fn is_word(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// `re.sub(r'\b(a|an|the)\b', ' ', text)`.
fn remove_articles(text: &str) -> String {
    let chars: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    'outer: while i < chars.len() {
        let at_boundary = i == 0 || !is_word(chars[i - 1]);
        if at_boundary {
            for article in ["a", "an", "the"] {
                let n = article.len();
                if chars[i..].iter().take(n).copied().eq(article.chars())
                    && i + n <= chars.len()
                    && (i + n == chars.len() || !is_word(chars[i + n]))
                {
                    out.push(' ');
                    i += n;
                    continue 'outer;
                }
            }
        }
        out.push(chars[i]);
        i += 1;
    }
    out
}

/// ALFRED's `normalize_answer`.
pub fn normalize_answer(s: &str) -> String {
    let lower = s.to_lowercase();
    let no_punc: String = lower
        .chars()
        .filter(|c| !PUNCTUATION.contains(*c))
        .collect();
    remove_articles(&no_punc)
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
}

fn tokens(s: &str) -> Vec<String> {
    if s.is_empty() {
        return Vec::new();
    }
    normalize_answer(s)
        .split(' ')
        .filter(|t| !t.is_empty())
        .map(String::from)
        .collect()
}

/// ALFRED's `compute_f1(gold, pred)`.
pub fn compute_f1(gold: &str, pred: &str) -> f64 {
    let g = tokens(gold);
    let p = tokens(pred);
    if g.is_empty() || p.is_empty() {
        return f64::from(u8::from(g == p));
    }
    let mut counts: HashMap<&str, i64> = HashMap::new();
    for t in &g {
        *counts.entry(t).or_default() += 1;
    }
    let mut same = 0;
    for t in &p {
        if let Some(c) = counts.get_mut(t.as_str()) {
            if *c > 0 {
                *c -= 1;
                same += 1;
            }
        }
    }
    if same == 0 {
        return 0.0;
    }
    let precision = same as f64 / p.len() as f64;
    let recall = same as f64 / g.len() as f64;
    2.0 * precision * recall / (precision + recall)
}

/// ALFRED's `compute_exact(gold, pred)`.
pub fn compute_exact(gold: &str, pred: &str) -> bool {
    normalize_answer(gold) == normalize_answer(pred)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalisation_matches_squad() {
        assert_eq!(
            normalize_answer("MoveAhead_25 RotateLeft_90"),
            "moveahead25 rotateleft90"
        );
        assert_eq!(
            normalize_answer("The Cat, a hat and an apple."),
            "cat hat and apple"
        );
        assert_eq!(normalize_answer("theatre another"), "theatre another");
        assert_eq!(normalize_answer("  A  "), "");
    }

    #[test]
    fn f1_examples() {
        let gold = "MoveAhead_25 MoveAhead_25 RotateLeft_90 PickupObject";
        assert_eq!(compute_f1(gold, gold), 1.0);
        assert!(compute_exact(gold, gold));
        // Bag of tokens: order is ignored by F1, not by exact match.
        let shuffled = "PickupObject RotateLeft_90 MoveAhead_25 MoveAhead_25";
        assert_eq!(compute_f1(gold, shuffled), 1.0);
        assert!(!compute_exact(gold, shuffled));
        // 2 of 3 predicted tokens are right, 2 of 4 gold tokens recalled:
        // p = 2/3, r = 1/2, f1 = 2pr/(p+r) = 4/7.
        let pred = "MoveAhead_25 MoveAhead_25 LookDown_15";
        assert!((compute_f1(gold, pred) - 4.0 / 7.0).abs() < 1e-12);
        assert_eq!(compute_f1(gold, "LookUp_15"), 0.0);
        assert_eq!(compute_f1("", ""), 1.0);
        assert_eq!(compute_f1(gold, ""), 0.0);
        assert_eq!(compute_f1("", gold), 0.0);
    }
}
