"""Property-based tests: random valid models, DEMs and points never crash the
ray tracing or the adjustment; random invalid inputs raise the project's own
exception types."""

import numpy as np
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from rpcblock.core.data.measurements import Measurements
from rpcblock.core.errors import MeasurementError, RpcBlockError
from rpcblock.core.geometry.dem import Dem
from rpcblock.core.geometry.raytrace import TraceStatus, trace
from rpcblock.core.geometry.rpc import RpcModel

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])


def _rpc(seed, lat, lon, gsd_deg, tilt):
    """A plausible pushbroom-like RPC: affine in lon/lat with a height
    parallax and small random higher-order terms."""
    rng = np.random.default_rng(seed)
    samp_num = np.zeros(20)
    line_num = np.zeros(20)
    samp_num[1], samp_num[3] = 1.0, tilt
    line_num[2], line_num[3] = -1.0, 0.3 * tilt
    samp_num[4:] = rng.normal(0, 1e-4, 16)
    line_num[4:] = rng.normal(0, 1e-4, 16)
    den = np.r_[1.0, rng.normal(0, 1e-4, 19)]
    scale_deg = 5000 * gsd_deg
    return RpcModel("r", line_off=5000.0, samp_off=5000.0, lat_off=lat, lon_off=lon,
                    height_off=500.0, line_scale=5000.0, samp_scale=5000.0, lat_scale=scale_deg,
                    lon_scale=scale_deg, height_scale=800.0, line_num=line_num,
                    line_den=den.copy(), samp_num=samp_num, samp_den=den.copy(),
                    width=10000, height=10000)


def _dem(seed, m, relief, nodata_fraction):
    rng = np.random.default_rng(seed)
    n = 60
    x = np.linspace(0, 1, n)
    X, Y = np.meshgrid(x, x)
    z = 500 + relief * np.sin(2 * np.pi * rng.uniform(0.5, 4) * X + rng.uniform(0, 6)) * \
        np.cos(2 * np.pi * rng.uniform(0.5, 4) * Y)
    z[rng.random(z.shape) < nodata_fraction] = np.nan
    if np.all(np.isnan(z)):
        z[0, 0] = 500.0
    lon0 = m.lon_off - 1.3 * m.lon_scale
    lat1 = m.lat_off + 1.3 * m.lat_scale
    d = 2.6 * m.lon_scale / n
    return Dem(heights=z, geotransform=(lon0, d, 0, lat1, 0, -d), crs_wkt="")


@SETTINGS
@given(seed=st.integers(0, 10_000), lat=st.floats(-70, 70), lon=st.floats(-179, 179),
       gsd=st.floats(1e-6, 1e-4), tilt=st.floats(-0.5, 0.5), relief=st.floats(0, 2000),
       nodata=st.floats(0, 0.5), n=st.integers(1, 200))
def test_ray_tracing_never_crashes(seed, lat, lon, gsd, tilt, relief, nodata, n):
    m = _rpc(seed, lat, lon, gsd, tilt)
    dem = _dem(seed, m, relief, nodata)
    rng = np.random.default_rng(seed + 1)
    s = rng.uniform(-2000, 12000, n)     # some outside the image
    l = rng.uniform(-2000, 12000, n)
    r = trace(m, s, l, dem)
    assert r.status.shape == (n,)
    assert set(np.unique(r.status)) <= {int(v) for v in TraceStatus}
    ok = r.ok
    assert np.all(np.isfinite(r.lon[ok])) and np.all(np.isnan(r.lon[~ok]))
    if ok.any():
        ps, pl = m.project(r.lon[ok], r.lat[ok], r.h[ok])
        assert np.all(np.abs(ps - s[ok]) < 1e-2) and np.all(np.abs(pl - l[ok]) < 1e-2)


GARBAGE = st.one_of(st.none(), st.text(max_size=12), st.floats(allow_nan=True),
                    st.just(""), st.just("1 2 3"), st.just("nan"), st.just("inf"))


@SETTINGS
@given(key=st.sampled_from(["LINE_OFF", "SAMP_SCALE", "LAT_OFF", "LINE_NUM_COEFF",
                            "SAMP_DEN_COEFF", "HEIGHT_SCALE"]), value=GARBAGE)
def test_invalid_rpc_metadata_raises_project_errors(key, value):
    md = _rpc(1, 10, 10, 1e-5, 0.1).to_metadata()
    if value is None:
        del md[key]
    else:
        md[key] = str(value)
    try:
        RpcModel.from_metadata(md, "img")
    except RpcBlockError as exc:
        assert "img" in str(exc)
    else:
        # Accepted only when the value still reads as what the key needs.
        assert value is not None
        words = str(value).replace(",", " ").split()
        if key.endswith("_COEFF"):
            assert len(words) == 20
        else:
            assert np.isfinite(float(words[0])) and (float(words[0]) != 0 or key.endswith("OFF"))


@SETTINGS
@given(rows=st.lists(st.tuples(GARBAGE, GARBAGE, GARBAGE, GARBAGE), min_size=0, max_size=6))
def test_invalid_measurements_raise_project_errors(rows):
    """Garbage rows raise a MeasurementError naming the table (never another
    exception), exactly when an independent check finds a row unusable; the
    rows accepted come back as given."""
    def text(v):
        return str(v).strip() if v is not None else ""

    def number(v):
        try:
            return float(v)
        except (TypeError, ValueError):
            return None
    ids = [(text(r[0]), text(r[1])) for r in rows]
    coords = [(number(r[2]), number(r[3])) for r in rows]
    usable = bool(rows) and len(set(ids)) == len(ids) and all(
        p not in ("", "NULL", "None") and i not in ("", "NULL", "None") for p, i in ids) and all(
        s is not None and l is not None and np.isfinite(s) and np.isfinite(l) for s, l in coords)
    try:
        m = Measurements.from_rows([r[0] for r in rows], [r[1] for r in rows],
                                   [r[2] for r in rows], [r[3] for r in rows])
    except MeasurementError as exc:
        assert not usable and "measurements" in str(exc)
    else:
        assert usable
        assert m.point_id.tolist() == [p for p, _ in ids]
        assert m.sample.tolist() == [s for s, _ in coords]


@settings(max_examples=6, deadline=None, derandomize=True, phases=[Phase.explicit, Phase.generate],
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 1000), n_gcp=st.integers(0, 8), n_tp=st.integers(5, 60),
       relief=st.floats(0, 800), cams=st.sampled_from([("NAD",), ("FWD", "NAD", "BWD")]))
def test_adjustment_never_crashes_on_random_blocks(seed, n_gcp, n_tp, relief, cams):
    """Random valid blocks (any GCP count, relief, one or three cameras)
    adjust without an error, converge, and fit the measurements as well as
    their noise allows."""
    from dataclasses import replace as dc_replace

    from rpcblock.core.adjust.planar import planar_adjustment
    from rpcblock.core.simulate.block import generate, subset, th1_like
    from rpcblock.core.simulate.scenario import make_scenario
    spec = dc_replace(th1_like(), seed=seed, n_tp=n_tp, relief=relief, n_gcp=20,
                      dems=tuple(d for d in th1_like().dems if d.name == "srtm_like"))
    block = subset(generate(spec), cameras=cams)
    sc = make_scenario(block, n_gcp, "srtm_like")
    r = planar_adjustment(sc.problem, sc.dem)
    assert r.converged
    assert np.all(np.isfinite(r.state.lon)) and np.all(np.isfinite(r.state.lat))
    # The a-priori sigmas are the simulator's noise, so sigma0 is near 1
    # (0.72 to 1.12 on twelve such blocks; its spread at these redundancies
    # is 0.07 to 0.16). A wrong model or weight moves it out of this range.
    assert 0.5 < r.sigma0 < 1.6, r.sigma0
