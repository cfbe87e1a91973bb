import sys

from lerobot_dfx.cli import main

sys.exit(main())
