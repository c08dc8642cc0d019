"""The simulation result for people: its units table, data frame, CSV file, figure and repr.

One simulation of a shipped trial through ``huxley-casadi simulate --out``; the result the
command wrote is captured, and every check compares with its arrays."""
from __future__ import annotations

import csv
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi import cli
from huxley_casadi.commands import simulate as simulate_command
from huxley_casadi.io import load_animals
from huxley_casadi.simulation import presentation
from huxley_casadi.simulation.result import FIELDS, SimulationResult

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "data" / "virtual_lab.h5"
TRIAL = "sin_0.25mm_4Hz_con"      # 0.6 s, 1201 samples: the shortest sinusoid

pytestmark = pytest.mark.skipif(not SHIPPED.exists(), reason="data/virtual_lab.h5 not generated")


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """``simulate --out`` on animal 1's trial: the CSV path, the result it wrote, the trial."""
    out = tmp_path_factory.mktemp("result_api") / "sim.csv"
    seen = []

    def capture(*args, **kwargs):
        r = hc.simulate(*args, **kwargs)
        seen.append(r)
        return r

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(simulate_command, "simulate", capture)
        rc = cli.main(["simulate", "--data", str(SHIPPED), "--animal", "1", "--trial", TRIAL,
                       "--out", str(out), "--quiet"])
    assert rc == 0 and len(seen) == 1
    return dict(csv=out, result=seen[0], trial=load_animals(SHIPPED)[1].trial(TRIAL))


def _array_annotated(f: dataclasses.Field) -> bool:
    return "ndarray" in str(f.type)


def test_every_array_field_has_a_unit():
    """The one unit table covers every array field the result declares, and names no field
    the result does not have (a field added without its unit fails here)."""
    names = {f.name for f in dataclasses.fields(SimulationResult)}
    arrays = {f.name for f in dataclasses.fields(SimulationResult) if _array_annotated(f)}
    assert {"t", "force", "l_ce", "gamma", "q", "p_tot"} <= arrays
    assert arrays - set(FIELDS) == set(), "array fields without a unit in FIELDS"
    assert set(FIELDS) - names == set(), "FIELDS rows for fields the result does not have"
    for name, (unit, meaning) in FIELDS.items():
        assert unit and "[" not in unit and "," not in unit, name
        assert len(meaning) > 10, name
    # the units the docstring lists (help(SimulationResult)) are the table's
    for name, (unit, _) in FIELDS.items():
        assert f"    {name} : [{unit}]" in SimulationResult.__doc__


def test_columns_are_every_per_sample_array(sim):
    r = sim["result"]
    cols = r.columns()
    assert list(cols)[0] == "t"
    expected = [f.name for f in dataclasses.fields(r)
                if isinstance(getattr(r, f.name), np.ndarray)]
    assert list(cols) == expected and set(cols) <= set(FIELDS)
    assert all(v.shape == (1201,) for v in cols.values())
    assert FIELDS["force"][0] == "N" and FIELDS["l_ce"][0] == "m"
    assert FIELDS["p_tot"][0] == "W/kg" and FIELDS["j1"][0] == "1/s"


def test_to_dataframe_holds_the_arrays_and_their_units(sim):
    pytest.importorskip("pandas")
    r = sim["result"]
    df = r.to_dataframe()
    assert list(df.columns) == list(r.columns())
    assert len(df) == r.t.size
    for name, values in r.columns().items():
        np.testing.assert_array_equal(df[name].to_numpy(), values)
    assert df.attrs["units"] == {k: FIELDS[k][0] for k in r.columns()}
    assert df.attrs["trial"] == TRIAL and df.attrs["method"] == "collocation"
    named = r.to_dataframe(units=True)
    assert list(named.columns) == [f"{k} [{FIELDS[k][0]}]" for k in r.columns()]
    np.testing.assert_array_equal(named["force [N]"].to_numpy(), r.force)


def test_to_dataframe_without_pandas_says_how_to_install_it(sim, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)      # import pandas → ImportError
    with pytest.raises(ImportError) as e:
        sim["result"].to_dataframe()
    msg = str(e.value)
    assert "\n" not in msg and 'pip install "huxley_casadi[dataframe]"' in msg


def test_simulate_out_writes_units_in_the_header_and_reads_back(sim):
    r = sim["result"]
    with open(sim["csv"]) as f:
        header = next(csv.reader(f))
    assert header == [f"{k} [{FIELDS[k][0]}]" for k in r.columns()]
    assert header[:3] == ["t [s]", "force [N]", "f_ce [N]"] and "p_tot [W/kg]" in header
    data = np.loadtxt(sim["csv"], delimiter=",", skiprows=1)
    assert data.shape == (r.t.size, len(header))
    for j, values in enumerate(r.columns().values()):
        np.testing.assert_allclose(data[:, j], values, rtol=1e-9, atol=0, err_msg=header[j])
    # 10 significant digits, not %.18e: a row stays short
    first = Path(sim["csv"]).read_text().splitlines()[1]
    assert "e+00" not in first and max(len(c) for c in first.split(",")) <= 17
    # and the measured force of the trial is what the model's force approximates
    assert np.max(np.abs(data[:, 1] - sim["trial"].force)) < 0.05 * r.force.max()


def test_repr_is_one_short_line_without_arrays(sim):
    r = sim["result"]
    s = repr(r)
    assert "\n" not in s and len(s) < 160
    assert "array" not in s and "[" not in s and "..." not in s
    assert f"trial={TRIAL!r}" in s and "method='collocation'" in s
    assert "samples=1201" in s and "duration=600 ms" in s
    assert f"peak force={r.force.max() * 1e3:.4g} mN" in s
    assert str(r) == s


@pytest.mark.parametrize("value,unit,text", [(0.02154, "N", "21.54 mN"), (1.0, "s", "1 s"),
                                             (0.6, "s", "600 ms"), (2500.0, "N", "2.5 kN"),
                                             (3.2e-6, "N", "3.2 µN")])
def test_si_prefixes_of_the_repr(value, unit, text):
    assert presentation._si(value, unit) == text


def test_plot_draws_the_four_panels_with_units(sim):
    from matplotlib.figure import Figure

    r, trial = sim["result"], sim["trial"]
    fig = r.plot(trial)
    try:
        assert isinstance(fig, Figure)
        axes = fig.axes
        assert len(axes) == 4
        labels = [ax.get_ylabel() for ax in axes]
        assert labels == [r"$l_\mathrm{CE}$ [mm]", r"$F$ [mN]", r"$\gamma$, $q$ [1]",
                          r"$P_\mathrm{met}$ [W kg$^{-1}$]"]
        assert axes[-1].get_xlabel() == r"$t$ [s]"
        # the traces are the result's arrays, in display units
        l_ce = axes[0].get_lines()[0]
        np.testing.assert_array_equal(l_ce.get_xdata(), r.t)
        np.testing.assert_allclose(l_ce.get_ydata(), r.l_ce * 1e3, rtol=1e-15)
        force = {ln.get_label(): ln for ln in axes[1].get_lines()}
        assert set(force) == {"measured", r"$F_\mathrm{SEE}$ (model)", r"$F_\mathrm{CE}$",
                              r"$F_\mathrm{PEE}$"}
        np.testing.assert_allclose(force[r"$F_\mathrm{SEE}$ (model)"].get_ydata(),
                                   r.force * 1e3, rtol=1e-15)
        power = {ln.get_label(): ln for ln in axes[3].get_lines()}
        np.testing.assert_allclose(power[r"$P_\mathrm{tot}$"].get_ydata(), r.p_tot, rtol=0)
        # every symbol is in a legend, and no text leaves the canvas
        for ax in axes[1:]:
            assert ax.get_legend() is not None
        fig.canvas.draw()
        tight, page = fig.get_tightbbox(fig.canvas.get_renderer()), fig.bbox_inches
        assert (tight.x0 >= page.x0 - 0.01 and tight.y0 >= page.y0 - 0.01
                and tight.x1 <= page.x1 + 0.01 and tight.y1 <= page.y1 + 0.01), tight
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)
