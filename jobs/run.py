"""Ray job entrypoint for the main job: ``ray job submit -- python jobs/run.py [--scenario paper]``.

Thin shell over ``vk run`` (same arguments); it also runs as a plain script.
"""

import sys

from vk.cli import main

if __name__ == "__main__":
    sys.exit(main(["run", *sys.argv[1:]]))
