//! Choosing widget choices by value, not by label.
//!
//! Cameras and libgphoto2 print the same setting in many ways (`1/125`,
//! `0.0080s`, `f/5.6`, `5.6`, `ISO 400`); translated builds print them in
//! other words still. Each function here parses every choice the camera
//! offers into a number and picks the one that matches what is asked.

use hemi::ShutterSpeed;

/// Parses a shutter-speed choice into seconds: `1/125`, `0.0080s`, `30`,
/// `2.5"`, `1 1/3`, `0"3` (Canon's 0.3 s). `None` for Bulb and the like.
pub fn parse_shutter_seconds(choice: &str) -> Option<f64> {
    let c = choice
        .trim()
        .trim_end_matches('s')
        .trim_end_matches('"')
        .trim();
    if c.is_empty() {
        return None;
    }
    // Canon writes 0.3 s as 0"3.
    let c = c.replace('"', ".");
    if let Some((whole, frac)) = c.split_once(' ') {
        let w: f64 = whole.parse().ok()?;
        let (n, d) = frac.split_once('/')?;
        let v = w + n.trim().parse::<f64>().ok()? / d.trim().parse::<f64>().ok()?;
        return (v > 0.0).then_some(v);
    }
    if let Some((n, d)) = c.split_once('/') {
        let v = n.trim().parse::<f64>().ok()? / d.trim().parse::<f64>().ok()?;
        return (v.is_finite() && v > 0.0).then_some(v);
    }
    let v: f64 = c.parse().ok()?;
    (v.is_finite() && v > 0.0).then_some(v)
}

/// Parses an aperture choice: `f/5.6`, `5.6`, `F5.6`.
pub fn parse_aperture(choice: &str) -> Option<f64> {
    let c = choice.trim();
    let c = c
        .strip_prefix("f/")
        .or_else(|| c.strip_prefix("F/"))
        .or_else(|| c.strip_prefix('f'))
        .or_else(|| c.strip_prefix('F'))
        .unwrap_or(c);
    let v: f64 = c.trim().parse().ok()?;
    (v.is_finite() && v > 0.0).then_some(v)
}

/// Parses an ISO choice: `400`, `ISO 400`. `Auto` gives `None`.
pub fn parse_iso(choice: &str) -> Option<u32> {
    let c = choice.trim();
    let c = c.strip_prefix("ISO").unwrap_or(c).trim();
    c.parse().ok()
}

/// The speed of the set whose label's time is nearest `seconds` in stops,
/// with that distance.
fn nearest_label(seconds: f64) -> (ShutterSpeed, f64) {
    ShutterSpeed::all()
        .map(|s| (s, (s.label_seconds().log2() - seconds.log2()).abs()))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .expect("the set is not empty")
}

/// The resolution of a printed number: 1e-4 for `0.0002s`, 0 for `1/125`.
fn printed_resolution(choice: &str) -> f64 {
    let c = choice.trim().trim_end_matches('s');
    if c.contains('/') {
        return 0.0;
    }
    match c.split_once('.') {
        Some((_, f)) => 10f64.powi(-(f.chars().take_while(|c| c.is_ascii_digit()).count() as i32)),
        None => 0.0,
    }
}

/// The choice that stands for `wanted`: its time's nearest speed of the set
/// is `wanted`, within 1/6 stop or within the rounding of the printed value
/// (libgphoto2 prints 1/4000 s as `0.0002s`). A camera that lacks the speed
/// gets no neighbour.
pub fn pick_shutter(choices: &[String], wanted: ShutterSpeed) -> Option<String> {
    choices
        .iter()
        .filter_map(|c| {
            let secs = parse_shutter_seconds(c)?;
            let (speed, dist) = nearest_label(secs);
            let close =
                dist <= 1.0 / 6.0 || (secs - wanted.label_seconds()).abs() <= printed_resolution(c);
            (speed == wanted && close).then_some((c, dist))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(c, _)| c.clone())
}

/// The choice equal to `wanted` within 3% (f/5.6 is 5.66 in some lists).
pub fn pick_aperture(choices: &[String], wanted: f64) -> Option<String> {
    let (best, rel) = choices
        .iter()
        .filter_map(|c| parse_aperture(c).map(|a| (c, (a / wanted - 1.0).abs())))
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    (rel <= 0.03).then(|| best.clone())
}

/// The choice equal to `wanted`.
pub fn pick_iso(choices: &[String], wanted: u32) -> Option<String> {
    choices
        .iter()
        .find(|c| parse_iso(c) == Some(wanted))
        .cloned()
}

/// Whether a capture-target choice means the memory card (in the C locale
/// libgphoto2 says `Memory card`; some bodies say `card` or `Card`).
pub fn is_card_target(choice: &str) -> bool {
    choice.to_ascii_lowercase().contains("card")
}

/// Whether a focus-mode choice is manual focus (`Manual`, `MF`).
pub fn is_manual_focus(choice: &str) -> bool {
    let c = choice.trim().to_ascii_lowercase();
    c.contains("manual") || c == "mf"
}

/// Whether a drive-mode choice takes one photograph per release (`Single`;
/// not `Continuous`, a self-timer or a burst).
pub fn is_single_drive(choice: &str) -> bool {
    let c = choice.trim().to_ascii_lowercase();
    c.starts_with("single") && !c.contains("timer") && !c.contains("continuous")
}

/// A shutter value read back (EXIF or widget) matches what was asked when
/// within 1/6 stop of the label's time.
pub fn shutter_matches(seconds: f64, wanted: ShutterSpeed) -> bool {
    seconds > 0.0 && (seconds.log2() - wanted.label_seconds().log2()).abs() <= 1.0 / 6.0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn list(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn shutter_labels_of_every_style_parse() {
        assert_eq!(parse_shutter_seconds("1/125"), Some(0.008));
        assert_eq!(parse_shutter_seconds("0.0080s"), Some(0.008));
        assert_eq!(parse_shutter_seconds("30"), Some(30.0));
        assert_eq!(parse_shutter_seconds("2.5\""), Some(2.5));
        assert_eq!(parse_shutter_seconds("0\"3"), Some(0.3));
        assert!((parse_shutter_seconds("1 1/3").unwrap() - 4.0 / 3.0).abs() < 1e-12);
        assert_eq!(parse_shutter_seconds("bulb"), None);
        assert_eq!(parse_shutter_seconds("1/0"), None);
    }

    #[test]
    fn shutter_is_picked_by_value_and_missing_speeds_are_refused() {
        let gphoto_generic = list(&[
            "0.0002s", "0.0003s", "0.0080s", "0.0333s", "0.3000s", "Bulb",
        ]);
        let s = |l| ShutterSpeed::from_label(l).unwrap();
        assert_eq!(
            pick_shutter(&gphoto_generic, s("1/125")).as_deref(),
            Some("0.0080s")
        );
        assert_eq!(
            pick_shutter(&gphoto_generic, s("1/30")).as_deref(),
            Some("0.0333s")
        );
        assert_eq!(
            pick_shutter(&gphoto_generic, s("1/4000")).as_deref(),
            Some("0.0002s")
        );
        assert_eq!(
            pick_shutter(&gphoto_generic, s("1/3200")).as_deref(),
            Some("0.0003s")
        );
        assert_eq!(
            pick_shutter(&gphoto_generic, s("0.3")).as_deref(),
            Some("0.3000s")
        );
        assert_eq!(pick_shutter(&gphoto_generic, s("1/60")), None);
        let canon = list(&["30", "1/125", "0\"3", "1/30"]);
        assert_eq!(pick_shutter(&canon, s("0.3")).as_deref(), Some("0\"3"));
    }

    #[test]
    fn aperture_iso_and_target() {
        let ap = list(&["f/4", "f/5.6", "f/8"]);
        assert_eq!(pick_aperture(&ap, 5.6).as_deref(), Some("f/5.6"));
        assert_eq!(
            pick_aperture(&list(&["5.7", "8"]), 5.6).as_deref(),
            Some("5.7")
        );
        assert_eq!(pick_aperture(&ap, 11.0), None);
        let iso = list(&["Auto", "100", "ISO 400"]);
        assert_eq!(pick_iso(&iso, 400).as_deref(), Some("ISO 400"));
        assert_eq!(pick_iso(&iso, 200), None);
        assert!(is_card_target("Memory card"));
        assert!(!is_card_target("Internal RAM"));
        assert!(is_manual_focus("Manual") && is_manual_focus("MF"));
        assert!(!is_manual_focus("One Shot") && !is_manual_focus("AI Servo"));
        assert!(is_single_drive("Single") && is_single_drive("Single: Silent"));
        assert!(!is_single_drive("Continuous") && !is_single_drive("Single: Self-timer 2 s"));
        assert!(shutter_matches(
            0.008,
            ShutterSpeed::from_label("1/125").unwrap()
        ));
        assert!(!shutter_matches(
            0.0167,
            ShutterSpeed::from_label("1/125").unwrap()
        ));
    }
}
