"""The ladder table: every rung's summary side by side, missing and incomplete rungs said as such."""
from mixerlab.report.ladder import table


def _summary(impeller, complete=True, pct=50.0):
    return {"impeller": impeller, "complete": complete, "revolutions_after_recolour": 6.6 if not complete else 13.3,
            "percent_mixed_at_13_rev": {"quadrants": pct, "annuli": pct / 2},
            "percent_from_start_at_13_rev": {"quadrants": pct - 1, "annuli": pct / 2 - 1},
            "omega_core_rad_s": 9.0, "knight_omega_rad_s": 10.0, "omega_profile": [[0.5, 9.0], [0.9, 4.0]],
            "centroid_half_revolutions": 1.2, "settled_bed_depth_m": 0.027, "settled_solids_fraction": 0.58,
            "mixing_constant_per_rev": {"quadrants": 0.2, "annuli": 0.01}, "oscillation": {},
            "mean_torque_run_Nm": 0.012, "mean_power_run_W": 0.13, "max_overlap_fraction": 0.1234,
            "core_omega_by_layer_rad_s": [8.5, 7.0, 6.9], "core_spin_by_layer_rad_s": [42.25, -1.5, 1.0]}


def test_ladder_puts_the_rungs_side_by_side():
    text = table({"fast": {"blade": _summary("blade", pct=93.0), "disc": _summary("disc")},
                  "mid": {"blade": _summary("blade", complete=False, pct=80.0), "disc": _summary("disc")}})
    lines = {line.split(" | ")[0]: line for line in text.splitlines()}
    blade = lines["| Table 1, blade quadrants: % mixed after 13 rev (from the recolour state)"]
    assert "| 87 % | 93 % (92 %) | 80 % (79 %) (incomplete, 6.6 rev) | not run |" in blade
    assert "9.00 rad/s = 0.90" in lines["| disc: rigid core omega (r < R/2) / Knight's omega_D"]
    assert "| 0.40 |" in lines["| disc: omega over 0.85 R < r < 0.90 R / omega_D"]
    layers = lines["| disc: core omega of the first / second layer of particles / omega_D; the first's spin about r [rad/s]"]
    assert "| rigid core | 0.85 / 0.70; 42.2 | 0.85 / 0.70; 42.2 | not run |" in layers
    assert "12, 0.13" in lines["| blade: mean torque [mN m], power [W] in the run stage"]
    overlap = lines["| blade: largest overlap of the run [% of a contact diameter]"]
    assert "| - | 12.3 | 12.3 (incomplete, 6.6 rev) | not run |" in overlap
    assert "- / - / -" in lines["| blade: dominant oscillation of the quadrants' centroid radii / of their mean / of the quadrant CoV [Hz]"]


def test_every_rung_of_the_ladder_has_its_four_checked_presets():
    """`mixerlab reproduce --fidelity RUNG` runs RUNG-{blade,disc}-quadrants, and the annuli presets
    are their other colouring: each exists and is a valid config of that impeller and colouring."""
    from mixerlab.report.rungs import RUNGS
    from mixerlab.settings.config import Config
    from mixerlab.settings.presets import PRESET_DIR

    for rung, _ in RUNGS:
        for impeller in ("blade", "disc"):
            for colouring in ("quadrants", "annuli"):
                config = Config.from_toml(PRESET_DIR / f"{rung}-{impeller}-{colouring}.toml")
                assert (config.impeller.type, config.protocol.colouring) == (impeller, colouring)
