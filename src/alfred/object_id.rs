//! THOR object ids, `Type|+x.xx|+y.yy|+z.zz` (contract §1): how a
//! movable object's id is formatted from its `object_poses` position.
//!
//! Each coordinate is the float32 value taken to 7 significant digits,
//! then rounded half away from zero to 2 decimals on the decimal text (not
//! the binary double), with at least two integer digits, `+` for zero and
//! positive values, `-` for negative ones, and a negative value that rounds
//! to zero printed unsigned (`00.00`), like C#'s `+00.00;-00.00`.

/// Formats one coordinate of an object id.
pub fn format_coord(v: f64) -> String {
    let f = v as f32;
    // Far beyond any scene (validation keeps positions within 100 m): no
    // THOR id to match, so plain text rather than digit arithmetic that
    // would overflow.
    if !f.is_finite() || f.abs() >= 1e12 {
        return format!("{f}");
    }
    // Seven significant digits of the float32 value, as decimal text.
    let sci = format!("{:.6e}", f as f64);
    let (mant, exp) = sci.split_once('e').expect("scientific notation");
    let exp: i32 = exp.parse().expect("exponent");
    let negative = f < 0.0;
    let digits: Vec<u8> = mant
        .bytes()
        .filter(u8::is_ascii_digit)
        .map(|b| b - b'0')
        .collect();
    // value = 0.d1d2...d7 x 10^(exp + 1); hundredths = round(value * 100).
    // The digit at position p (0-based) has weight 10^(exp - p).
    // Keep digits with weight >= 10^-2, round on the next one (half away).
    let keep = (exp + 3).max(0) as usize; // digits with weight >= 0.01
    let mut kept: Vec<u8> = digits.iter().take(keep).copied().collect();
    while kept.len() < keep {
        kept.push(0);
    }
    let next = if exp + 3 < 0 {
        0
    } else {
        digits.get(keep).copied().unwrap_or(0)
    };
    // Digits entirely below 0.001 (exp + 3 < 0) never round up at the 3rd decimal.
    let round_up = next >= 5 && exp + 3 >= 0;
    let mut hundredths: u64 = kept.iter().fold(0u64, |acc, &d| acc * 10 + d as u64);
    if round_up {
        hundredths += 1;
    }
    let sign = match (negative, hundredths) {
        (true, 0) => "",
        (true, _) => "-",
        (false, _) => "+",
    };
    format!("{sign}{:02}.{:02}", hundredths / 100, hundredths % 100)
}

/// `Type|+x.xx|+y.yy|+z.zz` from a position.
pub fn object_id(object_type: &str, x: f64, y: f64, z: f64) -> String {
    format!(
        "{object_type}|{}|{}|{}",
        format_coord(x),
        format_coord(y),
        format_coord(z)
    )
}

/// Parses the position out of an object id (`Type|x|y|z[|...]`).
pub fn parse_object_id(id: &str) -> Option<(&str, f64, f64, f64)> {
    let mut it = id.split('|');
    let t = it.next()?;
    let x = it.next()?.parse().ok()?;
    let y = it.next()?.parse().ok()?;
    let z = it.next()?.parse().ok()?;
    Some((t, x, y, z))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimal_rounding_half_away_from_zero() {
        // 0.475 as float32 is 0.4749999940..., seven digits give 0.4750000,
        // which rounds to 0.48 (plain binary rounding would give 0.47).
        assert_eq!(format_coord(0.475), "+00.48");
        assert_eq!(format_coord(-0.475), "-00.48");
        assert_eq!(format_coord(1.0), "+01.00");
        assert_eq!(format_coord(0.0), "+00.00");
        // A negative value that rounds to zero prints unsigned.
        assert_eq!(format_coord(-0.004), "00.00");
        assert_eq!(format_coord(-0.0), "+00.00");
        assert_eq!(format_coord(12.345), "+12.35");
        assert_eq!(format_coord(-1.08), "-01.08");
        assert_eq!(format_coord(123.456), "+123.46");
        assert_eq!(format_coord(0.0049999), "+00.00");
        assert_eq!(format_coord(0.005), "+00.01");
        assert_eq!(format_coord(-3.999999), "-04.00");
        assert_eq!(
            object_id("Pan", -1.08, 0.95, -1.53),
            "Pan|-01.08|+00.95|-01.53"
        );
    }

    #[test]
    fn out_of_range_positions_do_not_panic() {
        assert_eq!(format_coord(1e39), "inf");
        assert_eq!(format_coord(f64::NAN), "NaN");
        assert_eq!(format_coord(-3e20), "-300000000000000000000");
        assert_eq!(format_coord(99999.996), "+99999.99");
    }

    #[test]
    fn parses_ids() {
        assert_eq!(
            parse_object_id("Fridge|-00.32|00.00|+03.60"),
            Some(("Fridge", -0.32, 0.0, 3.6))
        );
        assert_eq!(
            parse_object_id("Sink|+01.00|+00.90|-01.00|SinkBasin").map(|p| p.0),
            Some("Sink")
        );
        assert_eq!(parse_object_id("Nope"), None);
    }
}
