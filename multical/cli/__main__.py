import sys

from multical.cli.main import main

sys.exit(main())
