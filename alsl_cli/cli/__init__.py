"""The command line: the typer app (`app.py`) and one Hydra entry per stage (`commands/`), a thin shell over
`pipeline` and `reports`."""
