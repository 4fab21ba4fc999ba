# A user plant: plant.target=module:Class names a subclass of alsl_cli.model.plants.Plant (n, m, f(x), g(x)), built
# without arguments. It is imported, checked (shapes of f and g at a test state) and built when the config is
# validated, so check-config refuses it as the stage would.
name: custom
target: null
