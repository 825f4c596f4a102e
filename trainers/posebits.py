"""LightningCLI entry of the posebit classifier.

    python -m trainers.posebits fit --config configs/posebits/train.yaml


The module and data module live in :mod:`posenet_hybrid.posebits.training`, so
``posenet-hybrid train-posebits`` runs the same thing from an installed package.
"""

from posenet_hybrid.posebits.training import main

if __name__ == "__main__":
    main()
