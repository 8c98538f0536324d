#!/usr/bin/env python3
"""Prints a run's metrics.jsonl as the markdown learning-curve table of a model card.

Usage: tools/curve-table.py RUN/metrics.jsonl [--from EPOCH]
One row per epoch: samples, train and validation loss, validation function accuracy
overall and per class, position MAE, training throughput and the epoch's minutes.
"""
import json
import sys


def main(argv):
    if not argv or argv[0].startswith("-"):
        sys.exit(__doc__.strip())
    first = 1
    if "--from" in argv:
        first = int(argv[argv.index("--from") + 1])
    rows = []
    with open(argv[0]) as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line:
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as e:
                sys.exit(f"{argv[0]}:{n}: not JSON ({e})")
    classes = None
    for r in rows:
        val = r.get("val") or {}
        classes = val.get("classes") or classes
    classes = classes or ["no_function", "grasp", "pour", "pound", "support"]
    head = ["epoch", "samples", "train loss", "val loss", "function acc", *classes,
            "MAE cm", "samples/s", "minutes"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---:|" * len(head))
    for r in rows:
        if r["epoch"] < first:
            continue
        val = r.get("val") or {}
        per = val.get("function_accuracy_per_class") or []
        pct = lambda x: "-" if x is None else f"{100 * x:.1f}%"
        cells = [
            str(r["epoch"]),
            f"{r['samples_seen']:,}",
            f"{r['train_loss']:.3f}",
            f"{val['loss']:.3f}" if "loss" in val else "-",
            pct(val.get("function_accuracy")),
            *[pct(per[i]) if i < len(per) else "-" for i in range(len(classes))],
            f"{val['position_mae_cm']:.2f}" if val.get("position_mae_cm") is not None else "-",
            f"{r['train_samples_per_s']:.1f}",
            f"{r['seconds'] / 60:.1f}",
        ]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])
