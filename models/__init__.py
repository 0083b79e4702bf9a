"""MJCF models shipped with quadmj (installed as the package ``quadmj.models``)."""
