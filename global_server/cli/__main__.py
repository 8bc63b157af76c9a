import sys

from global_server.cli import main

sys.exit(main())
