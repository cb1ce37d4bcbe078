"""One module per DVC stage, named as the stage; each is ``run(ctx) -> metrics``.

Run by DVC: ``python -m rwip.stages.<stage> --config-dir . --config-name params [key=…]``
(the composed, tracked ``params.yaml``; outputs go to the project's tracked folders).
Run by hand: ``python -m rwip.stages.<stage> [overrides…] [--multirun]`` composes
``conf/`` and writes under Hydra's own output folder.
"""
