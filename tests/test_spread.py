"""Dense meshes: point features computed at a subsample and handed to every vertex (`Spread`), and the prior
computed beside the network (a callable, on a worker thread in the Rigger)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch
import trimesh
from _tiny_models import batch
from test_skinning_prior import _capsule_rig, backbones, distances, prior_config

from viprig.baselines.geodesic_prior import geodesic_prior
from viprig.errors import RigError
from viprig.models.skinning_layers import Spread
from viprig.models.skinning_predictor import SkinningPredictor, predict_weights, propagation


def _perturbed(variant: str) -> SkinningPredictor:
    torch.manual_seed(0)
    m = SkinningPredictor(prior_config(variant)).eval()
    with torch.no_grad():  # open gates, so the adapters and the γ head act
        for p in m.parameters():
            if not p.any():
                p.normal_(0.0, 0.5)
    return m


@pytest.mark.parametrize("variant", ["full", "explicit"])
def test_a_spread_onto_the_query_rows_themselves_is_the_plain_head(variant):
    m = _perturbed(variant)
    pts, joints, hops, mask, lat, tokens = batch()
    d = distances()
    N = pts.shape[1]
    index = torch.stack([torch.arange(N), torch.roll(torch.arange(N), 1), torch.roll(torch.arange(N), 2)], 1)
    own = Spread(index=index, weight=torch.tensor([[1.0, 0.0, 0.0]]).expand(N, 3))
    with torch.no_grad():
        want = m(pts, joints, hops, mask, lat, tokens, prior=d, log=True)
        got = m(pts, joints, hops, mask, lat, tokens, prior=d, log=True, spread=own, chunk=37)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)


def test_spread_rows_blend_the_query_rows_features():
    h = torch.tensor([[[1.0, 0.0], [0.0, 2.0], [4.0, 4.0]]])  # (1, 3, 2)
    s = Spread(
        index=torch.tensor([[0, 1], [2, 2], [1, 0]]), weight=torch.tensor([[0.5, 0.5], [1.0, 0.0], [0.25, 0.75]])
    )
    torch.testing.assert_close(s.rows(h, slice(0, 3)), torch.tensor([[[0.5, 1.0], [4.0, 4.0], [0.75, 0.5]]]))
    torch.testing.assert_close(s.rows(h, slice(1, 2)), torch.tensor([[[4.0, 4.0]]]))


def test_propagation_weights_by_inverse_squared_distance():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0.25, 0, 0], [3, 0, 0]])
    index, weight = propagation(v, np.array([0, 1]), k=2)
    assert index.dtype == np.int64 and weight.dtype == np.float32
    np.testing.assert_allclose(weight.sum(1), 1, atol=1e-6)
    np.testing.assert_allclose(weight[0][index[0] == 0], 1, atol=1e-6)  # a subsample vertex is its own feature
    np.testing.assert_allclose(weight[1][index[1] == 1], 1, atol=1e-6)
    # 0.25 from the first, 0.75 from the second: weights 16 : 16/9, i.e. 0.9 : 0.1
    np.testing.assert_allclose(weight[2][np.argsort(index[2])], [0.9, 0.1], atol=1e-6)
    np.testing.assert_allclose(weight[3][np.argsort(index[3])], [4 / 13, 9 / 13], atol=1e-6)  # 1/9 : 1/4


def _inputs(dense: bool):
    """A capsule rig (subdivided once when ``dense``) as `predict_weights` reads it, with the prior backbone."""
    from viprig.pipeline import _shape_latents

    mesh, sk = _capsule_rig()
    if dense:
        mesh = trimesh.Trimesh(*trimesh.remesh.subdivide(mesh.vertices, mesh.faces), process=False)
    _, on = backbones()
    v, n = np.asarray(mesh.vertices, np.float32), np.asarray(mesh.vertex_normals, np.float32)
    with torch.no_grad():
        lat = _shape_latents(on, mesh)[0]
    return on, v, n, sk, lat, geodesic_prior(v, mesh.faces, sk)


def test_predict_weights_propagates_above_max_context_and_keeps_the_subsample_rows():
    on, v, n, sk, lat, d = _inputs(dense=True)
    M = len(v) // 3
    kw = {"prior": d, "max_context": M, "chunk": 64}
    exact = predict_weights(on, v, n, sk, lat, propagate=False, **kw)
    spread = predict_weights(on, v, n, sk, lat, **kw)
    np.testing.assert_allclose(spread.sum(1), 1, atol=1e-5)
    sub = np.sort(np.random.default_rng(0).choice(len(v), M, replace=False))  # predict_weights' subsample
    np.testing.assert_allclose(spread[sub], exact[sub], atol=1e-5)  # the same joints read the same points
    assert np.abs(spread - exact).sum(1).mean() < 0.1  # the rest blend their neighbours
    # at or below max_context nothing is subsampled: the two are the same computation
    np.testing.assert_array_equal(
        predict_weights(on, v, n, sk, lat, prior=d), predict_weights(on, v, n, sk, lat, prior=d, propagate=False)
    )


def test_a_callable_prior_is_called_once_and_gives_the_same_weights():
    on, v, n, sk, lat, d = _inputs(dense=False)
    calls = []
    got = predict_weights(on, v, n, sk, lat, prior=lambda: calls.append(1) or d)
    np.testing.assert_array_equal(got, predict_weights(on, v, n, sk, lat, prior=d))
    assert calls == [1]
    with pytest.raises(RigError, match="shape"):
        predict_weights(on, v, n, sk, lat, prior=lambda: d[:-1])


def test_the_rigger_computes_the_prior_on_a_worker_thread_and_passes_on_its_error(monkeypatch):
    import viprig.baselines
    from viprig.pipeline import Rigger

    mesh, sk = _capsule_rig()
    _, on = backbones()
    real = viprig.baselines.skinning_prior
    threads = []
    monkeypatch.setattr(
        viprig.baselines, "skinning_prior", lambda *a: threads.append(threading.current_thread().name) or real(*a)
    )
    rigger = Rigger(skinning_model=on)
    w = rigger.predict_skinning(mesh, sk)
    assert len(threads) == 1 and threads[0].startswith("viprig-prior")
    v = np.asarray(mesh.vertices, np.float32)
    d = np.asarray(real(v, np.asarray(mesh.faces), sk, "geodesic"), np.float32)
    np.testing.assert_array_equal(rigger._prior_memo[1], d)  # kept for a repaint, as the network read it
    np.testing.assert_array_equal(w, Rigger(skinning_model=on).predict_skinning(mesh, sk))  # seeds: the same rig

    def broken(*a):
        raise RigError("the prior failed")

    monkeypatch.setattr(viprig.baselines, "skinning_prior", broken)
    moved = type(sk)(sk.joints + np.float32([0.0, 0.05, 0.0]), sk.parents)
    with pytest.raises(RigError, match="the prior failed"):
        rigger.predict_skinning(mesh, moved)
    np.testing.assert_array_equal(rigger._prior_memo[1], d)  # the failed prior is not kept


def test_above_the_limit_the_rigger_computes_the_prior_first_on_its_own_thread(monkeypatch):
    import viprig.baselines
    import viprig.pipeline
    from viprig.pipeline import Rigger

    mesh, sk = _capsule_rig()
    _, on = backbones()
    beside = Rigger(skinning_model=on).predict_skinning(mesh, sk)
    real = viprig.baselines.skinning_prior
    threads = []
    monkeypatch.setattr(
        viprig.baselines, "skinning_prior", lambda *a: threads.append(threading.current_thread()) or real(*a)
    )
    monkeypatch.setattr(viprig.pipeline, "PRIOR_BESIDE_MAX_VERTICES", len(mesh.vertices) - 1)
    np.testing.assert_array_equal(Rigger(skinning_model=on).predict_skinning(mesh, sk), beside)
    assert threads == [threading.current_thread()]


def test_torch_gives_the_prior_thread_a_core_while_it_runs_and_takes_it_back(monkeypatch):
    import viprig.models.skinning_predictor as skp
    from viprig.pipeline import Rigger

    mesh, sk = _capsule_rig()
    _, on = backbones()
    seen = []
    real = skp.predict_weights
    monkeypatch.setattr(skp, "predict_weights", lambda *a, **k: seen.append(torch.get_num_threads()) or real(*a, **k))
    n = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        rigger = Rigger(skinning_model=on)
        rigger.predict_skinning(mesh, sk)  # a new prior, on the worker thread
        rigger.predict_skinning(mesh, sk)  # a repaint: the kept prior, no worker
        assert seen == [1, 2] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(n)
