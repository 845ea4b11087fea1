"""Profile variants the tests share (built with validated copies of the shipped profile)."""

from control_core.profile import Profile, with_changes


def without_dead_zone_inverse(profile: Profile) -> Profile:
    """The compensator set to the identity: for plants with no dead zone to invert."""
    comp = with_changes(
        profile.compensator,
        "test",
        small_offset_v=0.0,
        pos_offset_v=0.0,
        neg_offset_v=0.0,
        f_pos=1.0,
        f_neg=1.0,
        velocity_curve_v=(),
        velocity_curve_mm_s=(),
    )
    return with_changes(profile, "test", compensator=comp.model_dump())


def noiseless(profile: Profile) -> Profile:
    """No potentiometer noise and a 32-bit ADC."""
    pot = with_changes(profile.potentiometer, "test", noise_v=0.0, adc_bits=32)
    return with_changes(profile, "test", potentiometer=pot.model_dump())
