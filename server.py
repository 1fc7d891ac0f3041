"""pneumatic-lab's dashboard: ``python server.py [--host 0.0.0.0] [--port 8080]``."""

import sys

from lab.dashboard.app import main

if __name__ == "__main__":
    sys.exit(main())
