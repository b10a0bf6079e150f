"""``python -m ddt_lightning`` runs the same command as ``ddt-lightning``."""

from ddt_lightning.entry import main

if __name__ == "__main__":
    main()
