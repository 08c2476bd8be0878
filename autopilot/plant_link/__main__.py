"""``python -m autopilot.plant_link``: print the codec source generated from the field tables
(a reading aid: what the encoders and decoders actually execute)."""

from autopilot.plant_link.codec import GENERATED

if __name__ == "__main__":
    for name, fn in GENERATED.items():
        print(f"# ---- {name}\n{fn.__source__}")
