"""``python -m rwip.config [overrides…] > params.yaml``: print the composed configuration.

This is what ``dvc exp run`` does before running the pipeline (DVC's Hydra
composition); ``dvc repro`` uses the committed ``params.yaml`` as it is.
"""

import sys

import yaml

from rwip.config.load import compose_dict

print(yaml.safe_dump(compose_dict(sys.argv[1:]), sort_keys=False), end="")
