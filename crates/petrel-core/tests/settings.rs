//! Every settings struct validates its defaults and names the field it refuses.

use petrel_core::edge::EdgeSettings;
use petrel_core::prediction::TrackerSettings;
use petrel_core::relay::RelaySettings;
use petrel_core::tracker::AssociationSettings;

#[test]
fn the_defaults_are_valid() {
    EdgeSettings::default().validate().unwrap();
    TrackerSettings::default().validate().unwrap();
    RelaySettings::default().validate().unwrap();
    AssociationSettings::default().validate().unwrap();
}

#[test]
fn a_setting_out_of_range_is_named_with_its_value() {
    let e = EdgeSettings {
        gamma: 0.0,
        ..EdgeSettings::default()
    };
    let err = e.validate().unwrap_err();
    assert_eq!((err.field.as_str(), err.value.as_str()), ("gamma", "0"));
    let e = EdgeSettings {
        stale_after: f64::NAN,
        ..EdgeSettings::default()
    };
    assert_eq!(e.validate().unwrap_err().field, "stale_after");

    let mut r = RelaySettings::default();
    r.filter.accel_noise = -1.0;
    let err = r.validate().unwrap_err();
    assert_eq!(err.field, "filter.accel_noise");
    assert!(err.to_string().contains("-1"), "{err}");

    let a = AssociationSettings {
        history: 2,
        ..AssociationSettings::default()
    };
    assert_eq!(a.validate().unwrap_err().field, "history");
    let mut a = AssociationSettings::default();
    a.filter.settle_updates = 0;
    assert_eq!(a.validate().unwrap_err().field, "filter.settle_updates");
}
