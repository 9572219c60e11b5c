"""Ray job entrypoint: a kernel training sweep tracked in MLflow, the best registered.

    ray job submit --address http://127.0.0.1:8265 --working-dir . -- \\
        python jobs/train.py --config experiments/train/quick.yaml --tracking-uri http://MLFLOW:5000

Thin shell over ``vk train`` (same arguments). Under ``ray job submit`` it joins the
job's cluster; run directly, it starts a local Ray.
"""

import sys

from vk.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", *sys.argv[1:]]))
