"""Ray job entrypoint: closed-loop evaluation over layouts x variants, with a report and an MLflow run.

    ray job submit --address http://127.0.0.1:8265 --working-dir . -- \\
        python jobs/evaluate.py --config experiments/eval/quick.yaml --tracking-uri http://MLFLOW:5000

Thin shell over ``vk evaluate`` (same arguments). Under ``ray job submit`` it joins the
job's cluster; run directly, it starts a local Ray.
"""

import sys

from vk.cli import main

if __name__ == "__main__":
    sys.exit(main(["evaluate", *sys.argv[1:]]))
