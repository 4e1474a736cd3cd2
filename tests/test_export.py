"""ONNX export + policy card: onnxruntime/torch parity on real LandingEnv observations, onnx.checker,
and the torch-free runtime's refusal of mismatched or corrupt files."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from mavland.agent import QNetwork
from mavland.export import export_policy
from mavland.policy_runtime import OnnxPolicy, PolicyCardError, sha256_file
from mavland.train_config import TrainConfig

ROOT = Path(__file__).resolve().parents[1]

ENV = {"grayscale": True, "resolution_px": 64}


def _checkpoint(tmp_path, dueling=True, env=ENV, name="ck.pt"):
    torch.manual_seed(1)
    shape = (4, 64, 64) if env.get("grayscale") else (12, env.get("resolution_px", 84), env.get("resolution_px", 84))
    net = QNetwork(shape, 9, obs_layout="CHW", dueling=dueling)
    cfg = TrainConfig(env=dict(env), dueling=dueling)
    path = tmp_path / name
    torch.save({"online": net.state_dict(), "net_kwargs": net.kwargs, "config": cfg.to_dict(), "seed": 3,
                "global_step": 123, "git_sha": "abc", "train_wall_s": 4.5}, path)
    return path, net


def _real_observations(n=24, **env_kw):
    from mavland.landing_env import LandingEnv, LandingEnvConfig

    env = LandingEnv(LandingEnvConfig.randomized(**env_kw))
    rng = np.random.default_rng(0)
    out = []
    obs, _ = env.reset(seed=5)
    while len(out) < n:
        out.append(obs)
        obs, _, term, trunc, _ = env.step(int(rng.integers(9)))
        if term or trunc:
            obs, _ = env.reset(seed=len(out))
    return np.stack(out)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("exp")
    ck, net = _checkpoint(d)
    card = export_policy(ck, d / "pol", eval_episodes=0)
    return d, net, card


def test_onnx_checker_opset_and_card_fields(exported):
    import onnx

    d, net, card = exported
    model = onnx.load(str(d / "pol.onnx"))
    onnx.checker.check_model(model, full_check=True)
    assert card["onnx"]["opset"] >= 17
    assert model.graph.input[0].type.tensor_type.elem_type == onnx.TensorProto.UINT8  # scaling is in the graph
    ops = {n.op_type for n in model.graph.node}
    assert "Cast" in ops and "Conv" in ops
    assert card["onnx"]["sha256"] == sha256_file(d / "pol.onnx")
    assert card["observation"]["shape"] == [4, 64, 64] and card["frame_stack"] == 4
    assert len(card["actions"]["vx_vy_mps"]) == 9 and card["descent_mps"] == 0.1 and card["control_rate_hz"] == 10
    assert card["camera"]["hfov_deg"] > 0
    assert card["seed_ranges"]["training_run"]["train"].startswith(f"{(1 << 64) + (3 << 32)} + index")  # mavland.seeds, named in the card
    assert "report" not in card["seed_ranges"]  # nothing was evaluated (eval_episodes=0)
    assert card["training"]["seed"] == 3 and card["training"]["train_wall_s"] == 4.5
    assert card["training"]["config"]["env"] == ENV and card["code_version"]["train_git_sha"] == "abc"
    assert [st["global_step"] for st in card["training"]["stages"]] == [123]  # one stage: no init_from
    assert (d / "pol.onnx").stat().st_size < 5e6


def test_onnx_parity_on_real_env_observations(exported):
    d, net, _ = exported
    obs = _real_observations(**ENV)
    pol = OnnxPolicy(d / "pol.json")
    with torch.no_grad():
        ref = net(torch.from_numpy(obs)).numpy()
    got = np.stack([pol.q_values(o) for o in obs])
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)
    assert [pol.act(o) for o in obs] == list(ref.argmax(1))
    np.testing.assert_allclose(pol.q_values_batch(obs), ref, rtol=1e-4, atol=1e-5)


def test_rgb_plain_network_parity(tmp_path):
    env = {"grayscale": False, "resolution_px": 84}
    ck, net = _checkpoint(tmp_path, dueling=False, env=env)
    export_policy(ck, tmp_path / "rgb", eval_episodes=0)
    obs = _real_observations(n=6, **env)
    assert obs.shape[1:] == (12, 84, 84)
    pol = OnnxPolicy(tmp_path / "rgb.json")
    with torch.no_grad():
        ref = net(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(pol.q_values_batch(obs), ref, rtol=1e-4, atol=1e-5)


def _copy(exported, tmp_path):
    d, _, _ = exported
    for f in ("pol.json", "pol.onnx"):
        shutil.copy(d / f, tmp_path / f)
    return tmp_path / "pol.json", tmp_path / "pol.onnx"


def test_runtime_refuses_corrupt_onnx(exported, tmp_path):
    card, onnx_path = _copy(exported, tmp_path)
    data = bytearray(onnx_path.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 64] = b"\x00" * 64
    onnx_path.write_bytes(bytes(data))
    with pytest.raises(PolicyCardError, match="sha256"):
        OnnxPolicy(card)
    # even with a card that vouches for the corrupt bytes, onnxruntime's load failure is reported clearly
    onnx_path.write_bytes(bytes(data[: len(data) // 3]))  # truncated
    c = json.loads(card.read_text())
    c["onnx"]["sha256"] = sha256_file(onnx_path)
    card.write_text(json.dumps(c))
    with pytest.raises(PolicyCardError, match="cannot load"):
        OnnxPolicy(card)


def test_runtime_refuses_card_onnx_mismatch(exported, tmp_path):
    card, onnx_path = _copy(exported, tmp_path)
    c = json.loads(card.read_text())
    # 1. card observation shape != model input
    bad = json.loads(json.dumps(c))
    bad["observation"]["shape"] = [12, 84, 84]
    bad["onnx"]["input"]["shape"] = [None, 12, 84, 84]
    card.write_text(json.dumps(bad))
    with pytest.raises(PolicyCardError, match="shape"):
        OnnxPolicy(card)
    # 2. card internally inconsistent
    bad = json.loads(json.dumps(c))
    bad["onnx"]["input"]["shape"] = [None, 4, 32, 32]
    card.write_text(json.dumps(bad))
    with pytest.raises(PolicyCardError, match="disagrees"):
        OnnxPolicy(card)
    # 3. a different model swapped in under the card's name (sha256 differs)
    ck, _ = _checkpoint(tmp_path, env={"grayscale": False, "resolution_px": 84}, name="other.pt")
    export_policy(ck, tmp_path / "other", eval_episodes=0)
    card.write_text(json.dumps(c))
    shutil.copy(tmp_path / "other.onnx", onnx_path)
    with pytest.raises(PolicyCardError, match="sha256"):
        OnnxPolicy(card)
    # 4. ...and with its sha256 copied into the card, the input shape check catches it
    c2 = json.loads(json.dumps(c))
    c2["onnx"]["sha256"] = sha256_file(onnx_path)
    card.write_text(json.dumps(c2))
    with pytest.raises(PolicyCardError, match="input shape"):
        OnnxPolicy(card)
    # 5. corrupt card JSON, missing model, wrong observation at run time
    card.write_text("{not json")
    with pytest.raises(PolicyCardError, match="JSON"):
        OnnxPolicy(card)
    card.write_text(json.dumps(c))
    shutil.copy(exported[0] / "pol.onnx", onnx_path)
    pol = OnnxPolicy(card)
    with pytest.raises(ValueError, match="shape"):
        pol.q_values(np.zeros((4, 32, 32), np.uint8))
    onnx_path.unlink()
    with pytest.raises(PolicyCardError, match="not found"):
        OnnxPolicy(card)


def test_runtime_imports_no_torch(exported):
    d, _, _ = exported
    code = (
        "import sys; from mavland.policy_runtime import OnnxPolicy; import numpy as np; "
        f"p = OnnxPolicy({str(d / 'pol.json')!r}); p.act(np.zeros((4, 64, 64), np.uint8)); "
        "assert 'torch' not in sys.modules, 'torch imported'; print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr


def test_every_shipped_card_loads_and_each_robust_card_takes_its_clean_cards_inputs():
    """policies/*.json: each card's ONNX matches its sha256 and its name is its file's; each robust card
    (ddqn_robust beside ddqn_landing, dqn_robust beside the dqn_baseline it was trained from; docs/TRAINING.md)
    is flown by the same companion with the same observation (frames and telemetry), action table and
    algorithm as its clean card, and reports only report-seed episodes. The one difference allowed is the
    image size: the DDQN robust card takes 96 px frames (net_size small_x2, upsampled from its 48 px stages);
    the camera is the same (FOV, mount, orientation), its intrinsics scaled with the pixels."""
    from pathlib import Path

    from mavland.observation import CARD_OBSERVATION_DEFAULTS
    from mavland.policy_runtime import load_policy
    from mavland.seeds import CARD_REPORT_SEED, DEVELOPMENT_SEEDS

    root = Path(__file__).resolve().parents[1] / "policies"
    cards = {p.stem: p for p in sorted(root.glob("*.json"))}
    assert {"ddqn_landing", "ddqn_robust", "dqn_baseline", "dqn_robust", "ddqn_camera_only"} <= set(cards)
    for name, path in cards.items():
        pol = load_policy(path)  # refuses a sha256 mismatch
        assert pol.card["name"] == name and pol.card["onnx"]["sha256"] == sha256_file(root / pol.card["onnx"]["file"])
    landing, robust, dqn, dqn_robust = (json.loads(cards[n].read_text())
                                        for n in ("ddqn_landing", "ddqn_robust", "dqn_baseline", "dqn_robust"))
    # each robust card is its clean card's network on the robust distribution: same inputs, actions, algorithm
    for clean, rob in ((landing, robust), (dqn, dqn_robust)):
        size = ("width_px", "height_px", "shape")
        # a key an older card leaves out means its default (ObservationSpec.from_dict reads it so)
        ro, co = ({**CARD_OBSERVATION_DEFAULTS, **c["observation"]} for c in (rob, clean))
        assert {k: v for k, v in ro.items() if k not in size + ("camera",)} == \
            {k: v for k, v in co.items() if k not in size + ("camera",)} and rob["actions"] == clean["actions"]
        k = ro["width_px"] / co["width_px"]
        assert k in (1, 2) and ro["height_px"] == k * co["height_px"] and ro["shape"][0] == co["shape"][0]
        assert rob["network"]["size"] == ("small_x2" if k == 2 else clean["network"]["size"])
        cam_r, cam_c = ro["camera"], co["camera"]
        assert {c: v for c, v in cam_r.items() if c not in ("width_px", "height_px", "intrinsics_fx_fy_cx_cy")} == \
            {c: v for c, v in cam_c.items() if c not in ("width_px", "height_px", "intrinsics_fx_fy_cx_cy")}
        fx_r, fx_c = cam_r["intrinsics_fx_fy_cx_cy"][0], cam_c["intrinsics_fx_fy_cx_cy"][0]
        assert abs(fx_r - k * fx_c) < 1e-9  # the same field of view at k x the pixels
        # the card's lineage (newest stage first) shows a robust stage, and every stage is the same algorithm
        stages = rob["training"]["stages"]
        assert stages and stages[0]["train_distribution"] == rob["training"]["config"]["train_distribution"]
        assert any(st.get("train_distribution", "").startswith("robust") for st in stages)
        assert all((st["double"], st["dueling"]) == (rob["training"]["config"]["double"],
                                                     rob["training"]["config"]["dueling"]) for st in stages if "lr" in st)
        assert (rob["training"]["config"]["double"], rob["training"]["config"]["dueling"]) == \
            (clean["training"]["config"]["double"], clean["training"]["config"]["dueling"])
        assert rob["eval"]["randomized"]["episodes"] == 500  # the card report; a recipe adds 100 `paper` episodes
        for r in rob["eval"].values():
            assert r["seed"] == CARD_REPORT_SEED not in DEVELOPMENT_SEEDS and r["episodes"] >= 100
    assert dqn_robust["training"]["config"]["double"] is False and dqn_robust["training"]["config"]["dueling"] is False


def test_the_card_lists_every_training_stage_it_was_fine_tuned_from(tmp_path):
    """training.stages: this checkpoint's stage, then each init_from before it, newest first; a file that is
    not here ends the list as missing, a cycle as an error: the card never invents a stage."""
    from mavland.export import training_stages

    def stage(name, init_from, dist, lr):
        torch.manual_seed(1)
        net = QNetwork((4, 64, 64), 9, obs_layout="CHW")
        cfg = TrainConfig(env=dict(ENV)).to_dict() | {"init_from": init_from, "train_distribution": dist, "lr": lr}
        torch.save({"online": net.state_dict(), "net_kwargs": net.kwargs, "config": cfg, "seed": 3,
                    "global_step": 10, "train_wall_s": 1.0}, tmp_path / name)
        return tmp_path / name

    first = stage("a.pt", str(tmp_path / "gone.pt"), "randomized", 5e-4)
    second = stage("b.pt", str(first), "robust", 2.5e-5)
    last = stage("c.pt", str(second), "randomized", 5e-6)
    ck = torch.load(last, map_location="cpu", weights_only=False)
    stages = training_stages(last, ck)
    assert [(s.get("train_distribution"), s.get("lr")) for s in stages[:3]] == [
        ("randomized", 5e-6), ("robust", 2.5e-5), ("randomized", 5e-4)]
    assert stages[3] == {"checkpoint": str(tmp_path / "gone.pt"), "missing": True} and len(stages) == 4
    loop = stage("d.pt", str(tmp_path / "e.pt"), "robust", 1e-5)
    stage("e.pt", str(loop), "robust", 1e-5)
    looped = training_stages(loop, torch.load(loop, map_location="cpu", weights_only=False))
    assert len(looped) == 3 and looped[-1]["error"] == "init_from cycle"
    (tmp_path / "f.pt").write_bytes(b"not a checkpoint")
    torn = stage("g.pt", str(tmp_path / "f.pt"), "robust", 1e-5)
    out = training_stages(torn, torch.load(torn, map_location="cpu", weights_only=False))
    assert len(out) == 2 and "not a readable mavland checkpoint" in out[1]["error"]


@pytest.mark.parametrize("mangle, message", [
    (lambda c: c["onnx"].pop("sha256"), "onnx.sha256 = None: must be a non-empty string"),
    (lambda c: c["onnx"]["input"].update(name=5), "onnx.input.name = 5: must be a non-empty string"),
    (lambda c: c["onnx"].pop("output"), "onnx.output = None: must be a table"),
    (lambda c: c["onnx"]["output"].update(shape=[None, "x"]), "onnx.output.shape = .*'x' must be an integer"),
    (lambda c: c["observation"]["task"].pop("land_altitude_m"), "observation.task.land_altitude_m = None: must be a finite"),
    (lambda c: c["observation"]["task"].update(land_altitude_m=3.0), "land_altitude_m = 3.0: must be below start_altitude_m 2.8"),
    (lambda c: c["observation"]["task"].update(low_altitude_m=-1.0), "observation.task.low_altitude_m = -1.0: must be >= 0"),
    (lambda c: c.pop("actions"), "actions = None: must be a table"),
])
def test_a_mangled_card_section_is_refused_naming_its_dotted_key(tmp_path, mangle, message):
    """The card's sections read through mavkit.schema (nested tables, their descriptive keys let be): one
    PolicyCardError naming the file, the dotted key, the value and the rule, before the model is opened."""
    src = ROOT / "policies" / "ddqn_landing.json"
    c = json.loads(src.read_text())
    shutil.copy(src.with_suffix(".onnx"), tmp_path / c["onnx"]["file"])
    mangle(c)
    (tmp_path / "card.json").write_text(json.dumps(c))
    with pytest.raises(PolicyCardError, match=message) as exc:
        OnnxPolicy(tmp_path / "card.json")
    assert str(exc.value).startswith(str(tmp_path / "card.json")) and "\n" not in str(exc.value)
