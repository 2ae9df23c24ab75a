"""Training side: data, model, training, evaluation and export. The service never imports this."""
