"""Ray job entrypoint: generate (or resume) a VBOC dataset.

    ray job submit --address http://127.0.0.1:8265 --working-dir . -- \
        python jobs/generate.py --config experiments/vboc/quick.yaml

Thin shell over ``vk generate`` (same arguments). Under ``ray job submit`` it
joins the job's cluster; run directly, it starts a local Ray.
"""

import sys

from vk.cli import main

if __name__ == "__main__":
    sys.exit(main(["generate", *sys.argv[1:]]))
