"""The coupled run's two field methods behind one interface: `interface` (what a solve returns), `fem`, `iga`."""
