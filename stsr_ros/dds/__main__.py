"""``python -m stsr_ros.dds ADDRESS... -o FILE``: write a Fast DDS profile that binds to those addresses."""

import sys

from stsr_ros.dds import main

sys.exit(main())
