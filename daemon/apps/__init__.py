"""The commands (``intentd <command>``, one ``*_app.py`` each) and the demo: the top layer,
which wires the service, the offline tools and the adapters together."""
