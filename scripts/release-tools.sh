# Sourced by the model scripts: builds pour-sim and pour-model (release) and
# sets $bin to their directory and $data to where datasets live
# (POUR_DATA, default ~/.cache/mpnet-pour/data).
cd "$(dirname "${BASH_SOURCE[0]}")/.."
data="${POUR_DATA:-$HOME/.cache/mpnet-pour/data}"
cargo=${CARGO:-cargo}
$cargo build --release --locked -p pour-sim-io -p pour-model
target=$($cargo metadata --format-version 1 --no-deps |
    python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
bin="$target/release"

# Generates a recipe's pours (seed 1) into $data unless they are there;
# RECIPE-widened is the recipe in the widened acoustic randomisation.
dataset() {
    if [ ! -f "$data/$1/.complete" ]; then
        case "$1" in
        *-widened) "$bin/pour-sim" generate --recipe "${1%-widened}" --acoustics widened \
            --seed 1 --out "$data" ;;
        *) "$bin/pour-sim" generate --recipe "$1" --seed 1 --out "$data" ;;
        esac
        touch "$data/$1/.complete"
    fi
}
