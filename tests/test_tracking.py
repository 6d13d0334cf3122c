"""Tests of cavilib.tracking: linking with prediction and memory, classification, scores."""
import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings, strategies as st

from cavilib.errors import InputError
from cavilib.tracking import classify_tracks, link, tracking_scores


def _grid_bubbles(n, frames, vel, spacing=200.0, x0=0.0):
    """n bubbles on a grid, bubble i moving with vel[i] [px/frame]."""
    rows = []
    side = int(np.ceil(np.sqrt(n)))
    for i in range(n):
        p0 = np.array([x0 + (i % side) * spacing, (i // side) * spacing])
        for f in range(frames):
            p = p0 + vel[i] * f
            rows.append((f, p[0], p[1], 100.0 + i, i))
    return pd.DataFrame(rows, columns=["frame", "x", "y", "area_px", "truth"])


def _canon(tr):
    """Result as a set of sets of truth-row keys per track (label-independent)."""
    real = tr[~tr["interpolated"]]
    return sorted(tuple(sorted(zip(g["frame"], g["truth"]))) for _, g in real.groupby("bubble"))


vel_st = st.tuples(st.floats(-4, 4), st.floats(-4, 4))


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 12), frames=st.integers(3, 8), vels=st.lists(vel_st, min_size=12,
                                                                       max_size=12),
       offset=st.integers(-1000, 1000), seed=st.integers(0, 2**16))
def test_constant_velocity_linked_perfectly_and_invariant(n, frames, vels, offset, seed):
    df = _grid_bubbles(n, frames, np.array(vels[:n]))
    tr = link(df, search_range_px=10.0, memory=2)
    s = tracking_scores(tr, "truth")
    assert s.completeness == 1.0 and s.purity == 1.0 and s.id_switches == 0
    assert s.n_tracks == n
    # constant frame offset: same partition, same ids
    shifted = df.assign(frame=df["frame"] + offset)
    tr2 = link(shifted, search_range_px=10.0, memory=2)
    assert np.array_equal(tr2["bubble"].to_numpy(), tr["bubble"].to_numpy())
    # row order does not matter: same ids on the same rows
    shuf = df.sample(frac=1.0, random_state=seed)
    tr3 = link(shuf, search_range_px=10.0, memory=2)
    assert tr3.sort_index()["bubble"].tolist() == tr.sort_index()["bubble"].tolist()
    assert _canon(tr3) == _canon(tr)


def test_input_not_modified_and_copy_returned():
    df = _grid_bubbles(4, 5, np.full((4, 2), 3.0))
    before = df.copy()
    tr = link(df, search_range_px=8.0)
    pd.testing.assert_frame_equal(df, before)
    assert set(tr.index) == set(df.index) and "bubble" in tr and "bubble" not in df


def _one_bubble_with_gap(missing):
    f = np.arange(20)
    keep = (f < 5) | (f >= 5 + missing)
    f = f[keep]
    return pd.DataFrame({"frame": f, "x": 10.0 + 6.0 * f, "y": 50.0 + 0.5 * f,
                         "area_px": 100.0 + 2.0 * f, "truth": 0})


def test_memory_keeps_id_and_interpolates():
    df = _one_bubble_with_gap(2)          # frames 5, 6 missing
    tr = link(df, search_range_px=5.0, memory=3, initial_velocity_px=(5.0, 0.0))
    assert tr["bubble"].nunique() == 1
    gap = tr[tr["interpolated"]]
    assert gap["frame"].tolist() == [5, 6]
    np.testing.assert_allclose(gap["x"], 10.0 + 6.0 * np.array([5, 6]))
    np.testing.assert_allclose(gap["y"], 50.0 + 0.5 * np.array([5, 6]))
    np.testing.assert_allclose(gap["area_px"], 100.0 + 2.0 * np.array([5, 6]))   # interpolated
    assert gap["truth"].isna().all()          # integer columns: missing on gap rows
    assert (~tr["interpolated"]).sum() == len(df)
    assert tracking_scores(tr, "truth").id_switches == 0


def test_memory_exceeded_gives_new_id():
    df = _one_bubble_with_gap(5)
    tr = link(df, search_range_px=5.0, memory=3, initial_velocity_px=(5.0, 0.0))
    assert tr["bubble"].nunique() == 2
    assert not tr["interpolated"].any()
    first = tr[tr["frame"] < 5]["bubble"].unique()
    later = tr[tr["frame"] >= 10]["bubble"].unique()
    assert len(first) == len(later) == 1 and first[0] != later[0]


def test_predictor_keeps_identities_where_nearest_neighbour_swaps():
    # fast bubble A (12 px/frame) overtakes slow bubble B (2 px/frame) 2 px apart spanwise
    f = np.arange(8)
    a = pd.DataFrame({"frame": f, "x": -6.0 + 12.0 * f, "y": 0.0, "truth": 0})
    b = pd.DataFrame({"frame": f, "x": 30.0 + 2.0 * f, "y": 2.0, "truth": 1})
    df = pd.concat([a, b], ignore_index=True)
    pred = tracking_scores(link(df, search_range_px=15.0, predictor="last_displacement"),
                           "truth")
    nn = tracking_scores(link(df, search_range_px=15.0, predictor="none"), "truth")
    assert pred.id_switches == 0 and pred.purity == 1.0 and pred.n_tracks == 2
    assert nn.id_switches >= 2 and nn.purity < 1.0


def test_initial_velocity_prior_links_fast_bubbles_with_small_gate():
    df = _grid_bubbles(6, 10, np.full((6, 2), [20.0, 0.0]))
    without = tracking_scores(link(df, search_range_px=5.0), "truth")
    with_ = tracking_scores(link(df, search_range_px=5.0, initial_velocity_px=(19.0, 0.0)),
                            "truth")
    assert without.n_tracks == 60
    assert with_.completeness == 1.0 and with_.n_tracks == 6


def test_many_candidates_component_assignment_is_optimal():
    # a dense cluster: 30 bubbles 3 px apart moving together; gate 10 px -> one big component
    rng = np.random.default_rng(3)
    p0 = np.column_stack([np.arange(30) * 3.0, np.zeros(30)])
    rows = [(f, *(p0[i] + [4.0 * f, 0.0] + rng.normal(0, 0.05, 2)), i)
            for f in range(6) for i in range(30)]
    df = pd.DataFrame(rows, columns=["frame", "x", "y", "truth"])
    s = tracking_scores(link(df, search_range_px=10.0, initial_velocity_px=(4.0, 0.0)), "truth")
    assert s.completeness == 1.0 and s.id_switches == 0


def test_classify_merge_split_short_single():
    f = np.arange(20)
    rows = []
    # track 0 and 1 merge at frame 10: 1 ends at 9 next to 0, whose area doubles
    for k in f:
        rows.append((k, 10.0 * k, 0.0, 100.0 if k < 10 else 200.0, 0))
        if k < 10:
            rows.append((k, 10.0 * k, 8.0, 100.0, 1))
    # track 2 splits at frame 10: area halves, a new track starts next to it
    for k in f:
        rows.append((k, 10.0 * k, 300.0, 200.0 if k < 10 else 100.0, 2))
        if k >= 10:
            rows.append((k, 10.0 * k, 308.0, 100.0, 3))
    # a lone single and a short one
    for k in f:
        rows.append((k, 10.0 * k, 600.0, 80.0 + k, 4))
    for k in range(3):
        rows.append((k, 10.0 * k, 900.0, 50.0, 5))
    df = pd.DataFrame(rows, columns=["frame", "x", "y", "area_px", "truth"])
    tr = link(df, search_range_px=5.0, initial_velocity_px=(10.0, 0.0))
    assert tracking_scores(tr, "truth").purity == 1.0
    cls = classify_tracks(tr, min_length=8, neighbour_px=20.0)
    truth_of = tr.groupby("bubble")["truth"].first().astype(int)
    kinds = dict(zip(truth_of[cls["bubble"]].to_numpy(), cls["kind"]))
    assert kinds == {0: "merge", 1: "merge", 2: "split", 3: "split", 4: "single", 5: "short"}
    assert cls.attrs["counts"] == {"single": 1, "merge": 2, "split": 2, "short": 1}


def test_scores_definitions_on_hand_example():
    # truth 0: 4 detections, track 7 holds 3 of them, track 8 one (a switch and back)
    df = pd.DataFrame({"frame": [0, 1, 2, 3, 0, 1],
                       "truth": [0, 0, 0, 0, 1, 1],
                       "bubble": [7, 7, 8, 7, 9, 9],
                       "interpolated": False})
    s = tracking_scores(df, "truth")
    assert s.completeness == pytest.approx(5 / 6)
    assert s.purity == pytest.approx(1.0)
    assert s.id_switches == 2 and s.n_tracks == 3 and s.n_true == 2


@pytest.mark.parametrize("kwargs, word", [
    (dict(search_range_px=-1.0), "search_range_px"),
    (dict(search_range_px=0.0), "search_range_px"),
    (dict(search_range_px=5.0, memory=-1), "memory"),
    (dict(search_range_px=5.0, predictor="kalman"), "predictor"),
    (dict(search_range_px=5.0, pos_columns=("x", "z")), "'z'"),
    (dict(search_range_px=5.0, t_column="t"), "'t'"),
    (dict(search_range_px=5.0, initial_velocity_px=(1.0,)), "initial_velocity_px"),
])
def test_bad_inputs(kwargs, word):
    df = _grid_bubbles(2, 3, np.zeros((2, 2)))
    with pytest.raises(InputError, match=word):
        link(df, **kwargs)


def test_bad_values():
    df = _grid_bubbles(2, 3, np.zeros((2, 2)))
    with pytest.raises(InputError, match="'x'"):
        link(df.assign(x=np.nan), search_range_px=5.0)
    with pytest.raises(InputError, match="integer frame"):
        link(df.assign(frame=df["frame"] + 0.5), search_range_px=5.0)
    with pytest.raises(InputError, match="DataFrame"):
        link(df.to_numpy(), search_range_px=5.0)
    tr = link(df, search_range_px=5.0)
    with pytest.raises(InputError, match="area_px"):
        classify_tracks(tr.drop(columns="area_px"))
    with pytest.raises(InputError, match="truth_x"):
        tracking_scores(tr, "truth_x")


def test_size_scaled_gate_and_area_ratio():
    # a big bubble (r ~ 10 px) whose centroid jitters by 3 px, and a small one (r ~ 2 px)
    # passing 9 px from its prediction's path: one gate for all either loses the big one or
    # lets the small one's track jump; the size-scaled gate follows both
    rng = np.random.default_rng(4)
    rows = []
    for f in range(12):
        rows.append((f, 3.0 * f + rng.uniform(-3, 3), 0.0 + rng.uniform(-3, 3), 320.0, 0))
        rows.append((f, 3.0 * f, 30.0, 12.0, 1))
        if f in (5, 6):     # a clutter blob appears 7 px from the small bubble
            rows.append((f, 3.0 * f + 5.0, 37.0, 400.0, -1))
    df = pd.DataFrame(rows, columns=["frame", "x", "y", "area_px", "truth"])
    sized = link(df, search_range_px=25.0, initial_velocity_px=(3.0, 0.0),
                 area_column="area_px", gate_min_px=2.0, gate_radius_factor=1.5,
                 max_area_ratio=4.0)
    s = tracking_scores(sized.assign(truth=sized["truth"].where(sized["truth"] >= 0)), "truth")
    assert s.completeness == 1.0 and s.id_switches == 0
    # the small track never continued on the blob
    small = sized[sized["truth"] == 1]["bubble"].unique()
    assert set(sized.loc[sized["truth"] == -1, "bubble"]).isdisjoint(small)
    with pytest.raises(InputError, match="max_area_ratio"):
        link(df, search_range_px=5.0, area_column="area_px", max_area_ratio=0.5)
    with pytest.raises(InputError, match="negative"):
        link(df.assign(area_px=-1.0), search_range_px=5.0, area_column="area_px")


def test_classify_collapse_next_to_newborn_is_no_split():
    # bubble 0 collapses fast (area halves per frame) while a small unrelated bubble starts
    # 27 px away: the plain rule calls it a split, the contact and area checks do not
    rows = [(k, 3.0 * k, 0.0, 300.0 * 0.5 ** max(k - 10, 0), 0) for k in range(16)]
    rows += [(k, 10.0 + 3.0 * k, 25.0, 10.0 + k, 1) for k in range(11, 25)]
    # and a true split: bubble 2 halves while bubble 3 starts touching it with that area
    rows += [(k, 3.0 * k, 200.0, 200.0 if k < 10 else 100.0, 2) for k in range(20)]
    rows += [(k, 3.0 * k, 211.0, 100.0, 3) for k in range(10, 20)]
    df = pd.DataFrame(rows, columns=["frame", "x", "y", "area_px", "truth"])
    tr = link(df, search_range_px=5.0, initial_velocity_px=(3.0, 0.0))
    plain = classify_tracks(tr, min_length=4, neighbour_px=30.0)
    aware = classify_tracks(tr, min_length=4, neighbour_px=30.0, contact_margin_px=3.0,
                            partner_area_ratio=3.0)
    kind = lambda c: dict(zip(tr.groupby("bubble")["truth"].first()[c["bubble"]], c["kind"]))
    assert kind(plain)[0] == "split"
    assert kind(aware) == {0: "single", 1: "single", 2: "split", 3: "split"}


#: the stage's size-scaled gate and area-ratio check (the options the tests below vary on top)
_STAGE_LIKE = dict(search_range_px=25.0, memory=3, area_column="area_px", gate_min_px=4.0,
                   gate_radius_factor=1.5, max_area_ratio=4.0)


def _rebound_after_collapse():
    """A bubble convected at 2.5 px/frame grows to 240 px, collapses to a 7 px minimum and
    rebounds to 29 px in the next frame (the ci twin's bubble 198); its centroid jitters at the
    minimum. A pure area ratio of 4 rejects 7 -> 29 px although the radius grows 1.5 px."""
    grow = np.linspace(10.0, 240.0, 25)
    area = np.r_[grow, 200.0, 150.0, 100.0, 66.0, 31.0, 7.0, 29.0, 38.0, 47.0, 54.0, 60.0,
                 62.0, 60.0, 50.0, 35.0, 20.0]
    f = np.arange(area.size)
    y = np.where(area == 7.0, 21.5, 20.0)
    return pd.DataFrame({"frame": f, "x": 10.0 + 2.5 * f, "y": y, "area_px": area, "truth": 0})


def test_rebound_from_collapse_minimum_keeps_its_id():
    df = _rebound_after_collapse()
    opts = dict(_STAGE_LIKE, initial_velocity_px=(2.5, 0.0))
    pure = tracking_scores(link(df, **opts), "truth")
    assert pure.id_switches == 1 and pure.n_tracks == 2        # the rebound starts a new id
    slack = tracking_scores(link(df, radius_slack_px=1.0, **opts), "truth")
    assert slack.id_switches == 0 and slack.n_tracks == 1 and slack.completeness == 1.0


def test_rebound_from_a_deep_collapse_is_admitted_below_the_bubble_maximum():
    """Paper scale: 6 px minimum -> 59 px rebound (radius 1.4 -> 4.3 px, beyond ratio + slack);
    admitted because 59 px is below 0.8 x the bubble's 240 px maximum. A blob larger than the
    bubble's maximum is still refused."""
    df = _rebound_after_collapse()
    df.loc[df["area_px"] == 7.0, "area_px"] = 6.0
    df.loc[df["area_px"] == 29.0, "area_px"] = 59.0
    opts = dict(_STAGE_LIKE, initial_velocity_px=(2.5, 0.0), radius_slack_px=1.0)
    assert tracking_scores(link(df, **opts), "truth").id_switches == 1
    s = tracking_scores(link(df, rebound_area_share=0.8, **opts), "truth")
    assert s.id_switches == 0 and s.n_tracks == 1
    big = df.copy()
    big.loc[big["area_px"] == 59.0, "area_px"] = 400.0          # no rebound: a blob
    t = link(big, rebound_area_share=0.8, **opts)
    assert t.loc[t["area_px"] == 400.0, "bubble"].iloc[0] != t.loc[t["frame"] == 0, "bubble"].iloc[0]
    with pytest.raises(InputError, match="rebound_area_share"):
        link(df, rebound_area_share=0.0, **opts)


def _collapse_in_two_lobes():
    """Bubble 0 (2.5 px/frame, major axis 20 px) collapses as two spanwise lobes 10 px apart
    for 4 frames; the upper lobe then survives alone (the paper-scale twin's fragmentation).
    A small bubble 1 passes 12 px from a large 900 px region 2 (no fragment of it)."""
    rows = []
    for k in range(20):
        rows.append((k, 10.0 + 2.5 * k, 50.0, 150.0, 20.0, 0))
    for k in range(20, 24):
        x = 10.0 + 2.5 * k
        rows.append((k, x, 45.0, 40.0, 8.0, 0))
        rows.append((k, x, 55.0, 38.0, 8.0, 0))
    for k in range(24, 30):
        rows.append((k, 10.0 + 2.5 * k, 55.0, 30.0 + 5 * (k - 24), 8.0, 0))
    for k in range(30):
        rows.append((k, 10.0 + 2.5 * k, 150.0, 900.0, 60.0, 2))
        if k >= 10:
            rows.append((k, 10.0 + 2.5 * k, 178.0, 40.0, 7.0, 1))
    return pd.DataFrame(rows, columns=["frame", "x", "y", "area_px", "major_px", "truth"])


def test_lobes_of_a_collapsing_bubble_are_one_track():
    df = _collapse_in_two_lobes()
    opts = dict(_STAGE_LIKE, initial_velocity_px=(2.5, 0.0), radius_slack_px=1.0)
    plain = link(df, **opts)
    assert plain.loc[plain.truth == 0, "bubble"].nunique() == 2      # a lobe starts a track
    tr = link(df, extent_column="major_px", fragment_margin_px=2.0, **opts)
    assert tr.attrs["n_fragments"] == 4
    b0 = tr[tr.truth == 0]
    assert b0["bubble"].nunique() == 1
    assert not tr.duplicated(["bubble", "frame"]).any()
    lobes = b0[b0.frame.between(20, 23)]
    np.testing.assert_allclose(lobes["area_px"], 78.0)               # both lobes' area
    np.testing.assert_allclose(lobes["y"], (45 * 40 + 55 * 38) / 78.0)  # area-weighted centroid
    # the small bubble beside the large region keeps its own track and rows
    assert tr.loc[tr.truth == 1, "bubble"].nunique() == 1 and (tr.truth == 1).sum() == 20
    assert tr.loc[tr.truth == 2, "area_px"].eq(900.0).all()
    assert len(df) - len(tr) == 4 and df.equals(_collapse_in_two_lobes())   # input untouched
    with pytest.raises(InputError, match="extent_column"):
        link(df, fragment_margin_px=2.0, **opts)
    with pytest.raises(InputError, match="fragment_margin_px"):
        link(df, extent_column="major_px", fragment_margin_px=-1.0, **opts)


def _merge_blob_then_newborn():
    """Bubble A (truth 0) merges into a blob whose centroid jumps 9.5 px spanwise, the blob is
    lost, and 9 frames later a newborn bubble B (truth 1) appears where A's prediction lands
    if the blob's centroid jump is taken as A's velocity (the ci twin's bubbles 295 / 309)."""
    rows = []
    for k in range(10):                          # A: 2.6 px/frame at y = 92, growing
        rows.append((k, 72.0 + 2.6 * k, 92.0, 100.0 + 8.0 * k, 0))
    blob = (72.0 + 2.6 * 10 - 2.5, 92.0 + 9.5)     # frame 10: blob of A and an unseen neighbour
    rows.append((10, *blob, 373.0, -1))
    b0 = (blob[0] - 2.5 * 9 + 4.0, blob[1] + 9.5 * 9 + 4.0)
    for k in range(19, 40):                        # B: newborn, 2.6 px/frame, small, growing
        rows.append((k, b0[0] + 2.6 * (k - 19), b0[1], 7.0 + 1.5 * (k - 19), 1))
    df = pd.DataFrame(rows, columns=["frame", "x", "y", "area_px", "truth"])
    return df.assign(truth=df["truth"].where(df["truth"] >= 0))


def test_centroid_jump_of_an_area_jump_is_not_taken_as_velocity():
    df = _merge_blob_then_newborn()
    opts = dict(_STAGE_LIKE, memory=12, initial_velocity_px=(2.6, 0.0), radius_slack_px=1.0)
    naive = link(df, **opts)
    a_track = naive.loc[naive["truth"] == 0, "bubble"].unique()
    assert set(naive.loc[naive["truth"] == 1, "bubble"]) & set(a_track)   # wrong continuation
    assert tracking_scores(naive, "truth").id_switches == 1
    kept = link(df, velocity_area_jump=0.5, **opts)
    s = tracking_scores(kept, "truth")
    assert s.id_switches == 0 and s.purity == 1.0 and s.completeness == 1.0
    assert s.n_tracks == 2
    # the blob is still A's (the merge is left to classify_tracks), B is a track of its own
    a_kept = kept.loc[kept["truth"] == 0, "bubble"].unique()
    assert len(a_kept) == 1 and (kept.loc[kept["area_px"] == 373.0, "bubble"] == a_kept[0]).all()
    # a smooth growth (relative changes < 0.5) still updates the velocity: constant-velocity
    # bubbles with growing areas link as before
    grow = _grid_bubbles(6, 10, np.full((6, 2), [6.0, 1.0])).assign(
        area_px=lambda d: 50.0 * 1.2 ** d["frame"])
    s = tracking_scores(link(grow, search_range_px=10.0, area_column="area_px",
                             velocity_area_jump=0.5), "truth")
    assert s.completeness == 1.0 and s.id_switches == 0 and s.n_tracks == 6
    for kw, word in ((dict(velocity_area_jump=0.0), "velocity_area_jump"),
                     (dict(radius_slack_px=-1.0), "radius_slack_px")):
        with pytest.raises(InputError, match=word):
            link(df, search_range_px=5.0, area_column="area_px", **kw)


def test_newborn_seed_velocity_is_replaced_even_across_an_area_jump():
    # a bubble at 9 px/frame with a zero prior: its first link doubles the area, then it is
    # missed for 2 frames; only a measured velocity predicts it 27 px further on
    df = pd.DataFrame({"frame": [0, 1, 4, 5], "x": [0.0, 9.0, 36.0, 45.0], "y": 0.0,
                       "area_px": [20.0, 40.0, 40.0, 40.0], "truth": 0})
    tr = link(df, search_range_px=30.0, memory=3, area_column="area_px", gate_min_px=7.0,
              gate_radius_factor=1.0, velocity_area_jump=0.5)
    assert tr["bubble"].nunique() == 1 and tr["interpolated"].sum() == 2


def test_behaviour_objects_are_the_keywords():
    """Gate, Predictor, AreaRule and FragmentRule as objects give the keyword API's result; a
    FragmentRule that forbids any area growth absorbs no lobe."""
    from cavilib.tracking import AreaRule, FragmentRule, Gate, Predictor
    df = _collapse_in_two_lobes()
    kw = dict(_STAGE_LIKE, initial_velocity_px=(2.5, 0.0), radius_slack_px=1.0,
              extent_column="major_px", fragment_margin_px=2.0)
    ref = link(df, **kw)
    objs = link(df, gate=Gate(kw["search_range_px"], kw["gate_min_px"], kw["gate_radius_factor"]),
                predictor=Predictor("last_displacement", (2.5, 0.0), None),
                area_rule=AreaRule(kw["max_area_ratio"], 1.0, None),
                fragments=FragmentRule(2.0), memory=kw["memory"], area_column="area_px",
                extent_column="major_px")
    pd.testing.assert_frame_equal(ref, objs)
    none = link(df, fragments=FragmentRule(2.0, area_growth=0.0),
                **{k: v for k, v in kw.items() if k != "fragment_margin_px"})
    assert none.attrs["n_fragments"] == 0
    assert AreaRule(4.0, 0.0, 0.25).admits(np.array([5.0, 5.0]), np.array([2.0, 3.0]),
                                             np.array([10.0, 10.0])).tolist() == [True, True]
    assert AreaRule(4.0).admits(np.array([5.0]), np.array([2.0]), np.array([10.0])).tolist() \
        == [False]                                   # 5 > sqrt(4) x 2
    assert Gate(10.0, 2.0, 1.0).radius_px(np.array([3.0, 30.0]), np.array([4.0, 1.0])).tolist() \
        == [10.0, 10.0] and Gate(10.0, 2.0, 1.0).radius_px(np.array([1.0]), np.array([1.0])) == 3.0
    with pytest.raises(InputError, match="predictor"):
        link(df, search_range_px=5.0, predictor=Predictor("kalman"))
