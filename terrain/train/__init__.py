"""Training loop, evaluation, export to the model store and the `terrain-model` CLI."""
