"""Export of the model (huxley_casadi.export, docs/export.md): generated C, serialized
functions, Jacobians and their sparsity, the steady force–velocity function, the C example
and the command line.

The grid is coarse (dxi = 0.25 h, 27 points on the default window) so that the generated C compiles in a couple of
seconds; nothing here depends on the grid size except the nonzero counts, which are stated
in terms of N.
"""
from __future__ import annotations

import json
import math
import subprocess
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

import huxley_casadi as hc
from huxley_casadi import export as ex
from huxley_casadi import rates
from huxley_casadi.cli import main
from huxley_casadi.errors import UserError
from huxley_casadi.grid import BondGrid
from huxley_casadi.model import HuxleyModel
from huxley_casadi.steady_state import velocity_to_u

GCC = ex.find_compiler("gcc")
needs_gcc = pytest.mark.skipif(GCC is None, reason="gcc not installed")
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "c"
GRID = BondGrid(dxi=0.25)
N = GRID.n_points
P3 = hc.Parameters.virtual_animal(3)
#: CasADi's own codegen tests compile with these (plus -std=c89, which erf/expm1 rule out)
STRICT_CFLAGS = ("-std=c99", "-pedantic", "-Wall", "-Wextra", "-Wno-unused-parameter",
                 "-Werror", "-O2")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """One export (parametric + fixed for virtual animal 3), compiled when gcc is present."""
    out = tmp_path_factory.mktemp("export")
    t0 = time.perf_counter()
    manifest = ex.export(out, P3, label="animal3", grid=GRID, source="virtual animal 3",
                         compile=GCC is not None)
    manifest["total_time_s"] = time.perf_counter() - t0
    return out, manifest


@pytest.fixture(scope="module")
def functions():
    generic = ex.dae_function_set(GRID)
    return generic, ex.fix_parameters(generic, P3, "huxley_animal3")


def dae_point(seed=6, params=P3):
    """A non-trivial state: bridges attached on the window, mid activation, SEE and PEE
    both stretched, a stimulus on, the grid anchored so that it spans [x_lo, x_hi]."""
    rng = np.random.default_rng(seed)
    n = 0.4 * rng.random(N)
    x = np.concatenate([n, [0.6]])
    z = 1.03
    l_mtc = params.l_mtc_opt + 0.2e-3
    anchor = GRID.anchor(z * params.l_ce_opt, params.x_per_m) + 0.1
    return [x, z, 1.0, l_mtc, 3e-3, 0.37, 1.0, anchor, params.to_vector()]


def dense_outputs(f, args):
    return [np.asarray(ca.densify(r).full()) for r in f.call([ca.DM(a) for a in args])]


def assert_rel(actual, desired, rtol, what):
    """|a − d| ≤ rtol · max|d| over the whole output (entries near 0 are cancellation)."""
    a, d = np.asarray(actual, float), np.asarray(desired, float)
    scale = max(float(np.max(np.abs(d))), 1e-300)
    err = float(np.max(np.abs(a - d))) / scale
    assert err <= rtol, f"{what}: relative error {err:.2e} > {rtol:g}"


# -- the signatures and the equations ---------------------------------------------------
def test_names_and_signature(functions):
    generic, fixed = functions
    assert set(generic) == set(ex.FUNCTIONS) == set(fixed)
    for what in ("ode", "alg", "ode_jac", "alg_jac", "outputs"):
        f, g = generic[what], fixed[what]
        assert f.name() == f"huxley_{what}" and g.name() == f"huxley_animal3_{what}"
        assert f.name_in() == list(ex.INPUTS)
        assert g.name_in() == list(ex.INPUTS[:-1])
        assert f.size_in(0) == (N + 1, 1) and f.size_in(8) == (len(hc.Parameters.NAMES), 1)
    assert generic["ode_jac"].name_out() == ["ode_x", "ode_z", "ode_p"]
    assert generic["alg_jac"].name_out() == ["alg_x", "alg_z", "alg_p"]
    assert generic["outputs"].name_out() == list(HuxleyModel.OUTPUTS)
    assert generic["force_velocity"].name_in() == ["v_ce_rel", "p"]
    assert generic["force_velocity"].name_out() == ["f_rel", "j1", "j2"]


def test_exported_functions_are_the_models(functions):
    """The same numbers as HuxleyModel.dae_functions and output_function; v_mtc and t unused."""
    generic, _ = functions
    model = HuxleyModel(GRID)
    ode_m, alg_m = model.dae_functions()
    x, z, stim, l_mtc, v_mtc, t, xb, anchor, p = dae_point()
    margs = [x, z, stim, xb, l_mtc, anchor, p]
    for what, ref in (("ode", ode_m), ("alg", alg_m)):
        a = dense_outputs(generic[what], dae_point())[0]
        assert_rel(a, np.asarray(ref(*margs)), 1e-15, what)
        other = dae_point()
        other[4], other[5] = -0.05, 12.0          # v_mtc and t do not enter
        assert np.array_equal(dense_outputs(generic[what], other)[0], a)
    y = np.asarray(model.output_function(x, z, l_mtc, anchor, p)).ravel()
    outs = np.array([o.item() for o in dense_outputs(generic["outputs"], dae_point())])
    assert_rel(outs, y, 1e-15, "outputs")
    # blebbistatin: xb = 0 removes the attachment term of Eqn 7, dn_j/dt = −(f + g) n_j
    pt = dae_point()
    pt[6] = 0.0
    dn = dense_outputs(generic["ode"], pt)[0].ravel()[:N]
    xj = GRID.offsets + P3.x_per_m * z * P3.l_ce_opt - anchor
    fg = (rates.attachment_rate(xj, P3.f1, P3.sigma)
          + rates.detachment_rate(xj, P3.g1, P3.g2, P3.g3, P3.sigma))
    # (x_j recomputed in numpy: k l_CE − c ≈ 130 − 131 rounds differently, hence not 1e-15)
    np.testing.assert_allclose(dn, -fg * x[:N], rtol=1e-12)


def test_fixed_set_is_the_parametric_set_at_the_values(functions):
    """Equal up to rounding: baking p in folds constants, which rounds k l_CE differently;
    x_j = j Δξ + k l_CE − c cancels two numbers ≈ 130 h, and g varies like g2/σ, so the
    bound is what moving the anchor by one ulp does to the parametric set (× 4)."""
    generic, fixed = functions
    args = dae_point()
    nudged = list(args)
    nudged[7] = np.nextafter(args[7], np.inf)
    for what in ("ode", "alg", "ode_jac", "alg_jac", "outputs"):
        ref = dense_outputs(generic[what], args)
        ulp = dense_outputs(generic[what], nudged)
        for k, (a, b, c) in enumerate(zip(dense_outputs(fixed[what], args[:-1]), ref, ulp)):
            bound = 4 * np.abs(c - b) + 4e-16 * np.max(np.abs(b))
            assert np.all(np.abs(a - b) <= bound), f"{what} output {k}"
    pv = P3.to_vector()
    for v in (-1.0, 0.0, 0.5):
        a = [float(r) for r in fixed["force_velocity"](v)]
        b = [float(r) for r in generic["force_velocity"](v, pv)]
        np.testing.assert_allclose(a, b, rtol=1e-14)
    l_ref = 1.01 * P3.l_ce_opt
    assert float(fixed["anchor"](l_ref)) == pytest.approx(GRID.anchor(l_ref, P3.x_per_m),
                                                          rel=1e-15)


# -- Jacobians: sparsity and finite differences -----------------------------------------
def test_jacobian_sparsity_is_the_arrowhead(functions):
    """alg depends on every n_j and on z, not on γ; dn_j/dt on n_j, γ and z; dγ/dt on γ."""
    generic, fixed = functions
    for fs in (generic, fixed):
        alg_x, alg_z = fs["alg_jac"].sparsity_out(0), fs["alg_jac"].sparsity_out(1)
        assert alg_x.nnz() == N
        assert alg_x.get_col() == list(range(N))          # every n_j, not gamma (col N)
        assert alg_z.nnz() == 1
        ode_x, ode_z = fs["ode_jac"].sparsity_out(0), fs["ode_jac"].sparsity_out(1)
        assert ode_x.nnz() == 2 * N + 1
        expected = {(j, j) for j in range(N + 1)} | {(j, N) for j in range(N)}
        assert set(zip(ode_x.row(), ode_x.get_col())) == expected
        assert ode_z.nnz() == N and ode_z.row() == list(range(N))
        # dγ/dt depends on gamma, stim, tau_act and tau_deact only
        ode_p = fs["ode_jac"].sparsity_out(2)
        gamma_row = sorted(c for r, c in zip(ode_p.row(), ode_p.get_col()) if r == N)
        names = hc.Parameters.NAMES
        assert gamma_row == sorted([names.index("tau_act"), names.index("tau_deact")])


def central_fd(f, args, wrt, steps):
    """Fourth-order central differences of f's (dense) first output w.r.t. input ``wrt``:
    the bond lengths move with s_opt/h by 130 h per unit, so second-order differences
    would carry truncation errors of 1e-6 through the σ = 0.05 h features of f and g."""
    base = np.atleast_1d(np.asarray(args[wrt], dtype=float)).ravel()

    def at(i, shift):
        a = list(args)
        v = base.copy()
        v[i] += shift
        a[wrt] = v
        return dense_outputs(f, a)[0].ravel()

    return np.column_stack([(8 * (at(i, h) - at(i, -h)) - (at(i, 2 * h) - at(i, -2 * h)))
                            / (12 * h) for i, h in enumerate(steps)])


@pytest.mark.parametrize("what", ["ode", "alg"])
def test_jacobians_match_central_differences(functions, what):
    """Column by column (the parameters differ in scale by ten orders of magnitude), to
    1e-6 of the column plus the rounding noise of the differences: what one ulp of the
    anchor does to f (x_j = j Δξ + k l_CE − c cancels two numbers ≈ 130 h), over the step.
    That noise matters only for columns that vanish analytically (l_CE,opt drops out of
    x_j and f_isom, which depend on l_CE/l_CE,opt only)."""
    generic, _ = functions
    f, jac = generic[what], generic[f"{what}_jac"]
    args = dae_point()
    J = dense_outputs(jac, args)
    f0 = dense_outputs(f, args)[0]
    nudged = list(args)
    nudged[7] = np.nextafter(args[7], np.inf)
    noise = np.max(np.abs(dense_outputs(f, nudged)[0] - f0)) + 1e-16 * np.max(np.abs(f0))
    p = args[8]
    for k, (wrt, steps) in enumerate(((0, np.full(N + 1, 1e-6)), (1, [1e-7]),
                                      (8, 1e-6 * np.abs(p)))):
        fd = central_fd(f, args, wrt, steps)
        for c in range(fd.shape[1]):
            err = np.max(np.abs(J[k][:, c] - fd[:, c]))
            tol = 1e-6 * np.max(np.abs(J[k][:, c])) + 12 * noise / steps[c]
            assert err <= tol, f"{what} d/d{ex.INPUTS[wrt]}[{c}]: |AD − FD| {err:.2e} > {tol:.2e}"
        # and nothing outside the sparsity pattern
        pattern = np.asarray(ca.DM(jac.sparsity_out(k), 1).full()) != 0
        outside = np.abs(fd[~pattern]) if np.any(~pattern) else np.zeros(1)
        assert np.all(outside == 0.0), f"{what}: FD finds a dependence outside the pattern"


# -- generated C, shared libraries, serialized functions ---------------------------------
@needs_gcc
def test_generated_c_compiles_warning_free(exported):
    """The export compiles with -std=c99 -Wall -Werror -O2; also with the stricter flags of
    CasADi's own codegen tests (-pedantic -Wextra, unused parameters allowed)."""
    out, manifest = exported
    for key, s in manifest["sets"].items():
        assert s["library"] and (out / s["directory"] / s["library"]).exists(), key
        assert s["compile_time_s"] > 0
    assert manifest["cflags"][:4] == list(ex.CFLAGS)
    lib = out / "strict.so"
    dt = ex.compile_library(out / "parametric" / "huxley.c", lib, cflags=STRICT_CFLAGS)
    assert lib.exists() and dt > 0


@needs_gcc
def test_compiler_errors_are_reported_with_the_file(tmp_path):
    bad = tmp_path / "broken.c"
    bad.write_text("int f(void) { return undeclared; }\n")
    with pytest.raises(ex.CompileError) as e:
        ex.compile_library(bad, tmp_path / "libbroken.so")
    assert str(bad) in str(e.value) and "undeclared" in str(e.value)


@needs_gcc
@pytest.mark.parametrize("which", ["parametric", "animal3"])
def test_shared_library_matches_python_to_1e12(exported, functions, which):
    out, manifest = exported
    s = manifest["sets"][which]
    lib = str(out / s["directory"] / s["library"])
    fs = functions[0] if which == "parametric" else functions[1]
    args = dae_point()
    if which != "parametric":
        args = args[:-1]
    for what in ("ode", "alg", "ode_jac", "alg_jac", "outputs"):
        f = fs[what]
        g = ca.external(f.name(), lib)
        assert g.name_in() == f.name_in() and g.name_out() == f.name_out()
        for k in range(f.n_out()):
            assert g.sparsity_out(k) == f.sparsity_out(k)
        for a, b in zip(dense_outputs(g, args), dense_outputs(f, args)):
            assert_rel(a, b, 1e-12, f"{f.name()} (C)")
    fv, fv_c = fs["force_velocity"], ca.external(fs["force_velocity"].name(), lib)
    extra = [P3.to_vector()] if which == "parametric" else []
    for v in (-2.0, -0.1, 0.0, 0.3, 3.0):
        a = [float(r) for r in fv_c(v, *extra)]
        b = [float(r) for r in fv(v, *extra)]
        np.testing.assert_allclose(a, b, rtol=1e-12, err_msg=f"force_velocity({v})")


@pytest.mark.parametrize("which", ["parametric", "animal3"])
def test_serialized_functions_round_trip(exported, functions, which):
    out, manifest = exported
    s = manifest["sets"][which]
    fs = functions[0] if which == "parametric" else functions[1]
    args = dae_point() if which == "parametric" else dae_point()[:-1]
    assert set(s["casadi_files"]) == {f.name() for f in fs.values()}
    for what, f in fs.items():
        g = ca.Function.load(str(out / s["directory"] / s["casadi_files"][f.name()]))
        assert g.name() == f.name() and g.name_in() == f.name_in()
        assert g.name_out() == f.name_out()
        if what == "force_velocity":
            a = [float(r) for r in g(-0.7, *([P3.to_vector()] if which == "parametric" else []))]
            b = [float(r) for r in f(-0.7, *([P3.to_vector()] if which == "parametric" else []))]
            assert a == b
        elif what == "anchor":
            arg = [6e-3] + ([P3.to_vector()] if which == "parametric" else [])
            assert float(g(*arg)) == float(f(*arg))
        else:
            for a, b in zip(dense_outputs(g, args), dense_outputs(f, args)):
                assert np.array_equal(a, b), f.name()


def test_manifest_and_parameter_files(exported):
    out, m = exported
    assert m["casadi"] == ca.__version__ and m["huxley_casadi"] == hc.__version__
    assert m["grid"]["n_points"] == N and m["inputs"] == list(ex.INPUTS)
    assert m["state_layout"]["x"][0] == "n_0" and m["state_layout"]["x"][-1] == "gamma"
    assert len(m["state_layout"]["x"]) == N + 1
    pj = json.loads((out / "parameters.json").read_text())
    assert pj["names"] == list(hc.Parameters.NAMES)
    assert hc.Parameters.from_vector(pj["vector"]) == P3
    assert pj["parameters"] == P3.to_dict()
    np.testing.assert_array_equal(np.loadtxt(out / "parameters.txt"), P3.to_vector())
    # the example input is the consistent rest state: the residual vanishes there
    rows = [np.array(ln.split("#")[0].split(), float)
            for ln in (out / "example_input.txt").read_text().splitlines()]
    assert len(rows) == len(ex.INPUTS) and rows[0].size == N + 1
    alg = ex.dae_function_set(GRID)["alg"]
    assert abs(float(alg(*rows))) < 1e-12
    assert pj["rest_state"]["z"] == pytest.approx(float(rows[1][0]), rel=1e-15)


# -- the C example ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def example_exe(exported, tmp_path_factory):
    """examples/c/huxley_example.c built with gcc against the exported parametric set."""
    out, _ = exported
    gen = out / "parametric"
    exe = tmp_path_factory.mktemp("example") / "huxley_example"
    subprocess.run([GCC, *ex.CFLAGS, f"-I{gen}", "-o", str(exe),
                    str(EXAMPLE / "huxley_example.c"), str(gen / "huxley.c"), "-lm"],
                   check=True, capture_output=True, text=True)
    return exe


@needs_gcc
def test_c_example_prints_the_python_numbers(example_exe, functions, tmp_path):
    args = dae_point(seed=11)
    inp = tmp_path / "input.txt"
    ex.write_input_file(inp, args)
    res = subprocess.run([str(example_exe), str(inp)], check=True, capture_output=True,
                         text=True)
    lines = res.stdout.splitlines()
    generic, _ = functions
    assert lines[0].startswith("alg ")
    alg_py = float(generic["alg"](*args))
    assert float(lines[0].split()[1]) == pytest.approx(alg_py, rel=1e-12, abs=1e-15)
    jac = generic["alg_jac"].call([ca.DM(a) for a in args])
    i = 1
    for k, name in enumerate(("alg_x", "alg_z", "alg_p")):
        head = lines[i].split()
        sp = generic["alg_jac"].sparsity_out(k)
        assert head == [name, str(sp.size1()), str(sp.size2()), str(sp.nnz())]
        trip = np.array([ln.split() for ln in lines[i + 1:i + 1 + sp.nnz()]], float)
        assert list(trip[:, 0].astype(int)) == sp.row()
        assert list(trip[:, 1].astype(int)) == sp.get_col()
        assert_rel(trip[:, 2], np.asarray(jac[k].nonzeros()), 1e-12, name)
        i += 1 + sp.nnz()
    assert i == len(lines)


@needs_gcc
def test_c_example_reads_the_exported_rest_state(exported, example_exe):
    out, _ = exported
    res = subprocess.run([str(example_exe)], input=(out / "example_input.txt").read_text(),
                         capture_output=True, text=True, check=True)
    assert abs(float(res.stdout.split()[1])) < 1e-12
    # too few numbers: a one-line message and exit code 1
    bad = subprocess.run([str(example_exe)], input="0 0 0", capture_output=True, text=True)
    assert bad.returncode == 1 and "input 'x' needs" in bad.stderr


# -- the steady force–velocity function ----------------------------------------------------
def radau_free_reference(params, v):
    """Steady distribution by an explicit 8th-order Runge–Kutta (DOP853, rtol 1e-12) from
    the upstream end far into the tail: independent of both the export's closed-form cells
    and steady_state's exponential integrator."""
    P = params
    u = float(velocity_to_u(P, v))
    f = lambda x: rates.attachment_rate(x, P.f1, P.sigma)            # noqa: E731
    g = lambda x: rates.detachment_rate(x, P.g1, P.g2, P.g3, P.sigma)  # noqa: E731
    w = lambda x: rates.split_weight(x, P.x_split, P.sigma)          # noqa: E731
    m0 = quad(lambda x: f(x) / (f(x) + g(x)) * x, -1.0, 2.5, points=[0.0, 1.0],
              epsabs=1e-14, epsrel=1e-12, limit=400)[0]

    def rhs(x, y):
        n = y[0]
        return [(f(x) - (f(x) + g(x)) * n) / u, n * x, (1 - w(x)) * g(x) * n, w(x) * g(x) * n]

    if u < 0:
        span = (2.0, -1.0 - 60.0 * abs(u) / P.g2)
    else:
        xe = 2.0
        while (P.g1 * (xe ** 2 - 4.0) / 2 + P.g3 * (xe - 2.0)) / u < 70.0:
            xe += 0.5
        span = (-1.0, xe)
    sol = solve_ivp(rhs, span, [0.0, 0.0, 0.0, 0.0], method="DOP853", rtol=1e-12,
                    atol=1e-16, max_step=0.01)
    y = sol.y[:, -1] * math.copysign(1.0, u)
    return y[1] / m0, y[2], y[3]


@pytest.fixture(scope="module")
def fv():
    return ex.force_velocity_function()


@pytest.mark.parametrize("k,v", [(1, -1.0), (1, 1.0), (6, -1.0), (5, 1.0), (5, -5.0), (1, 5.0)])
def test_force_velocity_against_an_independent_ode_solution(fv, k, v):
    """Accuracy of docs/export.md: f_rel to 2e-8, J1, J2 to 2e-5 (relative); at v = −5 for
    animal 5 (g2 = 1.6e3) and v = +5 the tails beyond the grid carry a sizeable part."""
    P = hc.Parameters.virtual_animal(k)
    ref = radau_free_reference(P, v)
    got = [float(r) for r in fv(v, P.to_vector())]
    assert abs(got[0] - ref[0]) < 2e-8
    np.testing.assert_allclose(got[1:], ref[1:], rtol=2e-5)


@pytest.mark.parametrize("v", [-1.0, -0.1, 0.1, 1.0])
def test_force_velocity_matches_steady_state(fv, animal1, v):
    """Against steady_state(): the two agree to the accuracy of steady_state() itself at
    these velocities (≤ 1e-5 in f_rel and relative in J1, J2; docs/export.md)."""
    ss = hc.steady_state(animal1, float(velocity_to_u(animal1, v)))
    got = [float(r) for r in fv(v, animal1.to_vector())]
    assert abs(got[0] - ss.force_rel) < 2e-5
    np.testing.assert_allclose(got[1:], [ss.j1, ss.j2], rtol=2e-5)
    # and the curve of force_velocity(), on a few points of its own
    np.testing.assert_allclose(got[0], hc.force_velocity(animal1, v)[0], atol=2e-5)


def test_force_velocity_isometric_and_fourth_order(animal1):
    pv = animal1.to_vector()
    F = {dx: ex.force_velocity_function(dx=dx) for dx in (4e-3, 2e-3, 1e-3)}
    for f in F.values():
        assert float(f(0.0, pv)[0]) == pytest.approx(1.0, abs=1e-14)
    for v in (-1.0, 1.0):
        vals = [float(F[dx](v, pv)[0]) for dx in (4e-3, 2e-3, 1e-3)]
        order = math.log2(abs(vals[0] - vals[1]) / abs(vals[1] - vals[2]))
        assert 3.5 < order < 4.5, f"v = {v}: observed order {order:.2f}"


def test_force_velocity_derivatives(fv, animal1):
    """AD through the fold against central differences, in v (also through v = 0, where
    the marching direction switches) and in the rate parameters."""
    v, p = ca.MX.sym("v"), ca.MX.sym("p", len(hc.Parameters.NAMES))
    out = ca.vertcat(*fv(v, p))
    J = ca.Function("J", [v, p], [ca.jacobian(out, v), ca.jacobian(out, p)])
    pv = animal1.to_vector()

    def F(vv, pp):
        return np.array([float(r) for r in fv(vv, pp)])

    for v0 in (0.0, -0.5, 2.0):
        Jv, Jp = (np.asarray(a) for a in J(v0, pv))
        h = 1e-6
        fd = (F(v0 + h, pv) - F(v0 - h, pv)) / (2 * h)
        np.testing.assert_allclose(Jv.ravel(), fd, rtol=1e-6)
        for name in ("f1", "g2", "g3", "sigma", "s_opt"):
            i = hc.Parameters.NAMES.index(name)
            hp = 1e-6 * pv[i]
            up, dn = pv.copy(), pv.copy()
            up[i] += hp
            dn[i] -= hp
            fdp = (F(v0, up) - F(v0, dn)) / (2 * hp)
            scale = np.maximum(np.abs(fdp), 1e-8 * np.abs(F(v0, pv)) / pv[i])
            # the difference quotient's own resolution: F(up) and F(dn) are each rounded
            # (half an ulp of |F|), which for a derivative that is zero (f_rel in σ at v = 0:
            # F = 1 by M₀'s normalisation, AD 5e-19) leaves up to eps |F| / (2 hp) = 1.1e-9
            rounding = np.finfo(float).eps * np.abs(F(v0, pv)) / hp
            np.testing.assert_array_less(np.abs(Jp[:, i] - fdp),
                                         1e-5 * scale + 1e-12 + rounding)


# -- parameter files and the command line -------------------------------------------------
def test_parameter_files_flat_and_identification(tmp_path):
    flat = tmp_path / "flat.json"
    flat.write_text(json.dumps({"f1": 500.0, "F_max": 0.03, "l_ce_opt": 6.2e-3}))
    p, defaulted = ex.load_parameter_file(flat)
    assert (p.f1, p.F_max, p.l_ce_opt) == (500.0, 0.03, 6.2e-3)
    assert p.l_pee_slack == 6.2e-3 and "g2" in defaulted and "f1" not in defaulted
    ident = tmp_path / "animal_4.json"
    ident.write_text(json.dumps({
        "animal": 4, "rmse_rel": 5.2, "provenance": {"casadi": "3.8"},
        "static": {"F_max": 0.019, "l_ce_opt": 6.6e-3, "l_see_slack": 2.5e-3, "eps_pee": 0.7},
        "dynamic": {"f1": 720.0, "g2": 1.3e4, "g3": 460.0, "tau_act": 0.028,
                    "tau_deact": 0.07, "kappa": 0.34}}))
    p, defaulted = ex.load_parameter_file(ident)
    ref = hc.Parameters.virtual_animal(4)
    for name in hc.STATIC + hc.DYNAMIC:
        assert getattr(p, name) == getattr(ref, name)
    assert set(defaulted) == set(hc.Parameters.NAMES) - set(hc.STATIC) - set(hc.DYNAMIC)


@pytest.mark.parametrize("content,field", [
    ({"f_1": 3.0}, "'f_1'"),
    ({"static": {"F_max": "big"}}, "'static.F_max'"),
    ({"dynamic": [1, 2]}, "'dynamic'"),
    ({"f1": -5.0}, "f1"),
    ([1, 2, 3], "JSON object"),
])
def test_bad_parameter_files_are_one_line_errors(tmp_path, capsys, content, field):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(content))
    with pytest.raises(UserError) as e:
        ex.load_parameter_file(bad)
    assert str(bad) in str(e.value) and field in str(e.value)
    rc = main(["export", "--params", str(bad), "--dxi", "0.25", "--no-compile",
               "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 1 and len(err.strip().splitlines()) == 1 and str(bad) in err


def test_cli_export_virtual_and_params(tmp_path, capsys):
    out = tmp_path / "a2"
    rc = main(["export", "--virtual", "2", "--dxi", "0.25", "--no-compile", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert f"{N} points" in text            # the default extent at dxi = 0.25
    for rel in ("parametric/huxley.c", "parametric/huxley.h", "parametric/huxley_alg_jac.casadi",
                "animal2/huxley_animal2.c", "animal2/huxley_animal2_ode.casadi",
                "parameters.json", "parameters.txt", "manifest.json", "example_input.txt"):
        assert (out / rel).exists(), rel
    pj = json.loads((out / "parameters.json").read_text())
    assert pj["parameters"] == hc.Parameters.virtual_animal(2).to_dict()
    # round trip: the written parameters.json is itself a valid --params file
    out2 = tmp_path / "again"
    rc = main(["export", "--params", str(out / "parameters.json"), "--dxi", "0.25",
               "--no-compile", "--name", "copy", "--out", str(out2)])
    assert rc == 0
    assert json.loads((out2 / "parameters.json").read_text())["parameters"] == pj["parameters"]
    g = ca.Function.load(str(out2 / "copy" / "huxley_copy_alg.casadi"))
    assert g.name_in() == list(ex.INPUTS[:-1])
    capsys.readouterr()
    for argv in (["--virtual", "12"], ["--virtual", "1", "--dxi", "-1"],
                 ["--virtual", "1", "--name", "not-a-c-name"]):
        rc = main(["export", *argv, "--no-compile", "--out", str(tmp_path / "x")])
        assert rc == 1 and len(capsys.readouterr().err.strip().splitlines()) == 1
