"""Train the PointNet classifier the evaluation uses for Frechet distances, and ship it.

    python scripts/train_classifier.py [--out src/shapespace/evaluation/weights/pointnet_classifier.pt]
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from shapespace.evaluation.classifier import WEIGHTS, ClassifierTrainConfig, save_classifier, train_classifier


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(WEIGHTS))
    ap.add_argument("--steps", type=int, default=ClassifierTrainConfig.steps)
    a = ap.parse_args()
    torch.set_num_threads(2)
    t0 = time.time()
    model, info = train_classifier(ClassifierTrainConfig(steps=a.steps))
    info["seconds"] = round(time.time() - t0, 1)
    info["command"] = "python scripts/train_classifier.py"
    save_classifier(model, a.out, info)
    print(json.dumps(info, indent=2))


if __name__ == "__main__":
    main()
