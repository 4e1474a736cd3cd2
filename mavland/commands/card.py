"""`mavland card CARD`: how a policy card was made (its recipe and every stage) and what it measured."""

from __future__ import annotations

import argparse
import json
import sys

from mavkit.errors import ExitCode

HELP = "print a policy card's lineage (recipe, each stage's seed, steps, updates, wall time, commit, start) and report"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("card", help="a policy card (.json), e.g. policies/ddqn_landing.json")
    parser.add_argument("--json", action="store_true", help="the lineage as JSON (recipe, stages oldest first, eval)")
    parser.add_argument("--config", type=int, default=None, metavar="N",
                        help="print stage N's whole resolved config (TOML; 0 = the first stage)")


def run(args: argparse.Namespace) -> int:
    from mavland.policy_runtime import PolicyCardError, card_stages, read_card

    try:
        card = read_card(args.card)
    except PolicyCardError as exc:
        print(f"mavland card: error: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    tr = card.get("training", {})
    stages = card_stages(card)  # oldest first
    if args.config is not None:
        if not 0 <= args.config < len(stages) or not stages[args.config].get("config_toml"):
            have = [str(i) for i, s in enumerate(stages) if s.get("config_toml")]
            print(f"mavland card: error: --config {args.config}: the card records {len(stages)} stages, with a "
                  f"resolved config: {', '.join(have) or 'none'}", file=sys.stderr)
            return ExitCode.USAGE
        print(stages[args.config]["config_toml"], end="")
        return ExitCode.OK
    if args.json:
        print(json.dumps({"name": card.get("name"), "onnx_sha256": card["onnx"]["sha256"], "recipe": tr.get("recipe"),
                          "stages": stages, "eval": card.get("eval", {})}, indent=2))
        return ExitCode.OK
    print(f"card {card.get('name')}  onnx sha256 {card['onnx']['sha256'][:12]}  {tr.get('algorithm')}")
    rec = tr.get("recipe")
    if rec:
        print(f"recipe {rec['name']} ({rec['file']}, sha256 {rec['sha256'][:12]}), seed {rec['seed']}"
              + (f", --set {' '.join(rec['overrides'])}" if rec.get("overrides") else ""))
        print(f"  remake: {rec['command']}")
    else:
        print("recipe: none recorded (exported from a hand-run chain of stages)")
    print(f"{'#':>2} {'stage':<14} {'seed':>6} {'env steps':>10} {'updates':>8} {'train min':>9} {'commit':<12} started from")
    for i, s in enumerate(stages):
        if s.get("missing") or s.get("error"):
            print(f"{i:>2} {'?':<14} {s['checkpoint']}: {'missing' if s.get('missing') else s['error']}")
            continue
        if "onnx_sha256" in s and "seed" not in s:
            print(f"{i:>2} {'(card)':<14} {s.get('card')} onnx sha256 {s['onnx_sha256'][:12]}")
            continue
        tot = s.get("run_totals") or {}
        steps = tot.get("env_steps", s.get("global_step"))
        upd = tot.get("updates", s.get("updates"))
        wall = tot.get("train_wall_s", s.get("train_wall_s"))
        start = (s.get("init_from") or "scratch") if "init_from" in s else "? (not recorded)"
        if s.get("init_sha256"):
            start += f" (sha256 {s['init_sha256'][:12]})"
        print(f"{i:>2} {str(s.get('stage') or '-'):<14} {s.get('seed')!s:>6} {steps!s:>10} {upd!s:>8} "
              f"{(wall or 0) / 60:>9.1f} {str(s.get('git_sha') or '?')[:12]:<12} {start}")
    for preset, ev in (card.get("eval") or {}).items():
        err = ev.get("touchdown_error_m") if isinstance(ev.get("touchdown_error_m"), dict) else {}
        med, p95 = err.get("median"), err.get("p95")
        line = f"report {preset}: {ev.get('successes', '?')}/{ev.get('episodes', '?')} landed"
        if ev.get("success_rate") is not None:
            line += f" ({100 * ev['success_rate']:.1f} %)"
        if med is not None:
            line += f", touchdown median {100 * med:.2f} cm, p95 {100 * (p95 or 0):.2f} cm"
        print(line + f", seed {ev.get('seed', '?')}")
    return ExitCode.OK
