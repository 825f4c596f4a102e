"""Lightning entry points (``python -m trainers.<name> fit --config configs/...``)."""
