"""The viser lab: one session per browser tab (``engine`` holds the physics, ``app`` the page)."""
