"""The bundled generator weights: model.safetensors + config.json (docs/generate.md has the recipe)."""
