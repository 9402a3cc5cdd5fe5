"""Each person's utility against the pretraining budget, from hand-written `ple-jax compare --people` documents."""

import pytest

from ple_jax.errors import PleInputError
from ple_jax.evaluate.plots import people_table, plot_people_utility


def _doc(step: int, n_adapt: int, cells: dict) -> dict:
    """cells: {method: {person: (mean, se)}}; diffuser rows have no adaptation updates."""
    rows = [{"method": m, "adapt_updates": 0 if m == "diffuser" else n_adapt,
             "people_utility": {p: {"mean": v[0], "se": v[1], "episodes": 5} for p, v in per.items()}} for m, per in cells.items()]
    return {"task": "walker2d", "users": ["upright", "crouched"], "checkpoint_step": step, "config": {"n_adapt": n_adapt}, "rows": rows}


def test_people_table_lines_per_method_and_n_adapt_sorted_by_step(tmp_path):
    late = _doc(68500, 300, {"ple": {"upright": (0.4, 0.1), "crouched": (0.5, 0.2)}, "diffuser": {"upright": (0.3, 0.1), "crouched": (None, None)}})
    early = _doc(19000, 300, {"ple": {"upright": (1.4, 0.3), "crouched": (-1.4, 0.2)}, "diffuser": {"upright": (1.1, 0.3), "crouched": (-1.2, 0.2)}})
    # N_adapt 5000 at the late checkpoint; its diffuser row is the same unadapted planner: the first value is kept
    long = _doc(68500, 5000, {"ple": {"upright": (0.45, 0.1), "crouched": (0.0, 0.1)}, "diffuser": {"upright": (9.0, 0.0), "crouched": (9.0, 0.0)}})
    assert people_table([late, early]) == {
        "upright": {"ple": [(19000, 1.4, 0.3), (68500, 0.4, 0.1)], "diffuser": [(19000, 1.1, 0.3), (68500, 0.3, 0.1)]},
        "crouched": {"ple": [(19000, -1.4, 0.2), (68500, 0.5, 0.2)], "diffuser": [(19000, -1.2, 0.2)]},  # no full segment at 68500
    }
    t = people_table([late, early, long])
    assert set(t["upright"]) == {"ple (N_adapt 300)", "ple (N_adapt 5000)", "diffuser"}
    assert t["upright"]["ple (N_adapt 5000)"] == [(68500, 0.45, 0.1)] and t["upright"]["diffuser"][1] == (68500, 0.3, 0.1)
    png = plot_people_utility([late, early, long], tmp_path / "plots" / "people.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_people_plot_refuses_documents_without_people_utility(tmp_path):
    doc = _doc(100, 10, {"ple": {"upright": (0.1, 0.0)}})
    del doc["rows"][0]["people_utility"]
    with pytest.raises(PleInputError, match="people_utility"):
        people_table([doc])
    with pytest.raises(PleInputError, match="no compare documents"):
        plot_people_utility([], tmp_path / "x.png")


def test_people_table_against_a_config_value_of_a_guidance_sweep(tmp_path):
    """x='sample.v': one document per guidance strength; the unadapted planner ran once (one point, a band)."""
    def sweep(v: float, cells: dict) -> dict:
        doc = _doc(139500, 300, cells)
        doc["config"]["sample"] = {"u": 0.02, "v": v}
        return doc

    docs = [sweep(2.0, {"ple": {"upright": (0.9, 0.1)}}), sweep(0.5, {"ple": {"upright": (0.6, 0.2)}, "diffuser": {"upright": (0.5, 0.1)}})]
    assert people_table(docs, "sample.v") == {"upright": {"ple": [(0.5, 0.6, 0.2), (2.0, 0.9, 0.1)], "diffuser": [(0.5, 0.5, 0.1)]}}
    assert people_table(docs) == {"upright": {"ple": [(139500, 0.9, 0.1)], "diffuser": [(139500, 0.5, 0.1)]}}  # same step: first kept
    assert plot_people_utility(docs, tmp_path / "v.png", x="sample.v").stat().st_size > 10_000
    with pytest.raises(PleInputError, match="no 'sample.w'"):
        people_table(docs, "sample.w")
    with pytest.raises(PleInputError, match="'sample' is not a number"):
        people_table(docs, "sample")


def test_a_spread_within_the_error_bars_does_not_fill_the_y_axis():
    """widen_to/min_span: means 0.1 apart with s.e. 0.05 get a y-span of at least 8 s.e.; a wide spread keeps its
    own range; the normalized-score floor is 10 points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ple_jax.evaluate.plots import min_span, widen_to

    fig, ax = plt.subplots()
    ax.errorbar([1, 2], [0.50, 0.60], yerr=[0.05, 0.05])
    widen_to(ax, min_span([0.05, 0.05]))
    lo, hi = ax.get_ylim()
    assert hi - lo >= 0.4 - 1e-9 and lo < 0.5 and hi > 0.6
    fig2, ax2 = plt.subplots()
    ax2.plot([1, 2], [0.0, 50.0])
    before = ax2.get_ylim()
    widen_to(ax2, min_span([0.05], floor=10.0))
    assert ax2.get_ylim() == before
    assert min_span([0.1, None, float("nan")], floor=10.0) == 10.0 and min_span([2.0]) == 16.0
    plt.close(fig), plt.close(fig2)
