"""Independent reference implementations the project's code is held to (no conncbf imports)."""
