"""``python -m ddt_lightning`` runs the same CLI as ``ddt-lightning``."""

from ddt_lightning.cli import main

if __name__ == "__main__":
    main()
