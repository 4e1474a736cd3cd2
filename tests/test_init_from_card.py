"""`init_from` may name a shipped policy card (policies/<name>.json + its ONNX file): run directories are not
kept between machines, cards are, so a card must be a starting point for its next fine-tune stage. The weights
read back are the exported network's own, the new run's card keeps the old card's lineage, and a card that
does not fit (another network, a swapped or torn ONNX file) is refused with one ValueError naming the key."""

from __future__ import annotations

import json

import pytest
import torch

from mavland.agent import QNetwork
from mavland.export import export_policy, training_stages
from mavland.train import train
from mavland.train_config import TrainConfig
from mavland.weights import card_net_kwargs, load_init_weights

TEL = ("vel_fwd_mps", "vel_right_mps", "height_m")
ENV = {"grayscale": True, "resolution_px": 48, "telemetry": list(TEL)}  # the shipped robust card's input
CFG = dict(env=dict(ENV), env_preset="randomized", eval_preset="randomized", buffer_size=2_000, learning_starts=300,
           train_freq=1_000, eval_interval=10_000, eval_episodes=1, final_eval_episodes=1, final_candidates=1,
           checkpoint_interval=10_000, log_interval=200)


@pytest.fixture(scope="module")
def card(tmp_path_factory):
    """A real run on the landing env (telemetry inputs, 48 px), exported to a card without evaluation."""
    d = tmp_path_factory.mktemp("card")
    train(TrainConfig(**CFG, total_steps=1_400, seed=7), d / "a", progress=False)  # 1 update at 1,300 steps
    export_policy(d / "a" / "final.pt", d / "pol", eval_episodes=0)
    return d


def test_a_card_gives_back_the_exported_weights_bit_for_bit(card):
    src = torch.load(card / "a" / "final.pt", weights_only=False)
    kw = card_net_kwargs(json.loads((card / "pol.json").read_text()))
    assert kw == src["net_kwargs"]
    got = load_init_weights(card / "pol.json", src["net_kwargs"])
    assert set(got) == set(src["online"]) and all(torch.equal(src["online"][k], got[k]) for k in got)


def test_a_run_fine_tuned_from_a_card_starts_there_and_its_lineage_keeps_the_card(card, tmp_path):
    src = torch.load(card / "a" / "final.pt", weights_only=False)["online"]
    # 301 steps, learning_starts 300, train_freq 1,000: no update, so the end weights are the start weights
    train(TrainConfig(**CFG, total_steps=301, seed=8, init_from=str(card / "pol.json")), tmp_path / "b", progress=False)
    ck = torch.load(tmp_path / "b" / "final.pt", weights_only=False)
    assert all(torch.equal(src[k], ck["online"][k]) for k in src)
    stages = training_stages(tmp_path / "b" / "final.pt", ck)
    assert [st.get("seed") for st in stages] == [8, None, 7]
    assert stages[1]["card"] == "pol" and len(stages[1]["onnx_sha256"]) == 64
    assert stages[2]["checkpoint"].endswith("final.pt") and stages[2]["global_step"] == 1_400
    # the next export rewrites the card at that path; the lineage is the one the trainer read when b started
    first = json.loads((card / "pol.json").read_text())
    newer = dict(first, onnx=dict(first["onnx"], sha256="0" * 64), training=dict(first["training"], stages=[]))
    (card / "pol.json").write_text(json.dumps(newer))  # another card at the same path
    assert training_stages(tmp_path / "x.pt", {"config": {"init_from": str(card / "pol.json")}})[1]["onnx_sha256"] == "0" * 64
    again = training_stages(tmp_path / "b" / "final.pt", torch.load(tmp_path / "b" / "final.pt", weights_only=False))
    assert again == stages
    (card / "pol.json").write_text(json.dumps(first))


def test_a_card_of_another_network_or_with_a_swapped_onnx_file_is_refused(card, tmp_path):
    kw = torch.load(card / "a" / "final.pt", weights_only=False)["net_kwargs"]
    with pytest.raises(ValueError, match=r"'init_from'.*its network differs from this run's.*dueling: True there, False here"):
        load_init_weights(card / "pol.json", dict(kw, dueling=False))
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "pol.json").write_text((card / "pol.json").read_text())
    (bad / "pol.onnx").write_bytes((card / "pol.onnx").read_bytes()[:1000])  # torn: sha256 differs
    with pytest.raises(ValueError, match=r"'init_from'.*not a usable policy card.*sha256"):
        load_init_weights(bad / "pol.json", kw)
    (bad / "pol.json").write_text("{ not json")
    with pytest.raises(ValueError, match=r"'init_from'.*not a usable policy card"):
        load_init_weights(bad / "pol.json", kw)
    assert training_stages(bad / "x.pt", {"config": {"init_from": str(bad / "pol.json")}})[1]["error"].startswith(
        "not a readable policy card")
    # a card exported before cards kept their lineage (no training.stages): its own stage, then the rest missing
    old = json.loads((card / "pol.json").read_text())
    del old["training"]["stages"]
    (bad / "pol.json").write_text(json.dumps(old))
    stages = training_stages(bad / "x.pt", {"config": {"init_from": str(bad / "pol.json")}})
    assert stages[1] == {"checkpoint": str(bad / "pol.json"), "card": "pol", "onnx_sha256": old["onnx"]["sha256"]}
    assert stages[2] == {"checkpoint": f"{bad / 'pol.json'}: training.stages", "missing": True} and len(stages) == 3


def test_a_curve_starts_at_the_card_and_refuses_a_card_rewritten_since(card, tmp_path):
    import importlib.util
    from pathlib import Path

    from mavland.policy_runtime import OnnxPolicy
    from mavland.seeds import report_seed
    from mavland.train import evaluate_greedy, make_env

    root = Path(__file__).resolve().parent.parent
    spec = importlib.util.spec_from_file_location("training_curve", root / "tools" / "training_curve.py")
    tc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tc)
    pol_json = card / "pol.json"
    cfg = TrainConfig(**dict(CFG, eval_interval=300, eval_start=0), total_steps=600, seed=9, save_eval_snapshots=True,
                      init_from=str(pol_json))
    train(cfg, tmp_path / "c", progress=False)
    points = tc.curve(tmp_path / "c", seed=5, episodes=2, init_point=True)
    assert points[0]["step"] == 0 and points[0]["weights"] == str(pol_json) and len(points) >= 2
    envs = [make_env(cfg, cfg.eval_preset) for _ in range(2)]
    ev = evaluate_greedy(OnnxPolicy(pol_json).q_values_batch, envs, [report_seed(5, i) for i in range(2)])
    assert points[0]["success_rate"] == ev["success_rate"]
    first = pol_json.read_text()
    other = json.loads(first)
    ck = torch.load(tmp_path / "c" / "final.pt", weights_only=False)
    torch.manual_seed(123)
    ck["online"] = QNetwork(**ck["net_kwargs"]).state_dict()  # other weights, same network
    torch.save(ck, tmp_path / "other.pt")
    export_policy(tmp_path / "other.pt", tmp_path / "other", eval_episodes=0)
    other["onnx"]["sha256"] = json.loads((tmp_path / "other.json").read_text())["onnx"]["sha256"]
    (card / "pol.onnx").rename(card / "pol.onnx.keep")
    (card / "pol.onnx").write_bytes((tmp_path / "other.onnx").read_bytes())
    pol_json.write_text(json.dumps(other))
    try:
        with pytest.raises(SystemExit, match="not the .* the stage started from"):
            tc.curve(tmp_path / "c", seed=5, episodes=2, init_point=True)
    finally:
        pol_json.write_text(first)
        (card / "pol.onnx.keep").replace(card / "pol.onnx")
