//! What the model's integration tests share.

#![allow(dead_code)]

use silo_model::PressureLaw;

/// The three pressure closures, each with a name: the paper's law, Janssen (K = 0.5, wall
/// friction 0.55, no surcharge) and hydrostatic.
pub fn laws() -> [(&'static str, PressureLaw); 3] {
    [
        ("paper", PressureLaw::default()),
        (
            "janssen",
            PressureLaw::Janssen {
                k: 0.5,
                wall_friction: 0.55,
                surcharge: 0.0,
            },
        ),
        ("hydrostatic", PressureLaw::Hydrostatic { surcharge: 0.0 }),
    ]
}
