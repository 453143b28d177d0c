#!/usr/bin/env python3
"""Render the hand model gallery (poses and shapes) to docs/img/hand_gallery.png.

Usage: python scripts/render_hand.py [--out PATH] [--hand-model builtin|MANO_RIGHT.pkl]
"""
import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from dcgrasp_ros.commands.render import render_gallery  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--out', default=str(ROOT / 'docs/img/hand_gallery.png'))
    ap.add_argument('--hand-model', default='builtin')
    ap.add_argument('--seed', type=int, default=0)
    args = ap.parse_args(argv)
    print(f'wrote {render_gallery(args.out, args.hand_model, args.seed)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
