"""The learners' fit benchmark times what a run does, on a scene it is given."""

import copy

from testdata import TINY_LEARNER_CONF

from baselines.learning import backbone as bb
from baselines.learning import bench


def test_fit_benchmark_shares_the_feature_pass_and_posenets_model(
    tiny_scene, tmp_path, monkeypatch
):
    monkeypatch.setattr(bb, "default_weights_path", lambda: tmp_path / "absent.pth")
    conf = copy.deepcopy(TINY_LEARNER_CONF)
    conf["backbone"]["freeze_until"] = "inception4a"
    conf["train"]["epochs"] = 2
    names = ["bayesian-posenet", "posenet", "lstm"]
    rows = bench.bench_fits(names, "cpu", tiny_scene, overrides=conf)
    assert list(rows) == ["feature pass", *names]
    assert rows["feature pass"]["frames"] == len(tiny_scene.train_frames)
    assert rows["bayesian-posenet"]["shared"] == "posenet" and not rows["posenet"]["shared"]
    assert rows["posenet"]["epochs"] == rows["lstm"]["epochs"] == 2
    assert all(r["localize_ms"] > 0 for k, r in rows.items() if k != "feature pass")
    bench.print_fits(rows, "cpu")  # formats every row
