import argparse
import sys

from ._cli import add_arguments, run

parser = argparse.ArgumentParser(prog="python -m surfelcore.train")
add_arguments(parser)
sys.exit(run(parser.parse_args()))
