"""``python -m train``: the main job (see ``train.main``)."""

from train.main import main

main()
