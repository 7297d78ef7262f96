#!/usr/bin/env bash
# Several prjax variants against one PyTorch run, same arguments as ../shared/bench/compare.sh.
#   bash bench/compare_variants.sh MODE H W B D ITERS "VARIANT_ARGS" ["VARIANT_ARGS" ...]
# e.g.  bash bench/compare_variants.sh train 228 304 8 8 2 "--conv-impl xla" "--conv-impl fast"
# Each variant is one `python bench/step_time.py ... VARIANT_ARGS` under /usr/bin/time -v (peak RSS);
# the torch reference runs once at the end. Prints `uptime` before every run, one JSON line per run
# and the ratio prjax/torch of median seconds for each variant. Run from the repo root, venv active.
set -euo pipefail
mode=$1 h=$2 w=$3 b=$4 d=$5 n=$6; shift 6
tv=${PRJAX_TORCH_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/prjax-torch-venv}
here=$(cd "$(dirname "$0")" && pwd)
shared=${PRJAX_SHARED_BENCH:-$here/../../shared/bench}
args=(--mode "$mode" --height "$h" --width "$w" --batch "$b" --planes "$d" --iters "$n")
tmp=$(mktemp -d)
i=0
for v in "$@"; do
  echo "load: $(uptime | sed 's/.*load average: //')  variant: $v"
  # shellcheck disable=SC2086
  /usr/bin/time -v -o "$tmp/time$i" python "$here/step_time.py" "${args[@]}" $v | tail -n 1 > "$tmp/jx$i"
  rss=$(awk -F': ' '/Maximum resident/ {print $2}' "$tmp/time$i")
  echo "prjax[$v] (max RSS ${rss} kB): $(cat "$tmp/jx$i")"
  i=$((i + 1))
done
echo "load: $(uptime | sed 's/.*load average: //')  torch"
"$tv/bin/python" "$shared/torch_prnet.py" "${args[@]}" | tail -n 1 > "$tmp/pt"
echo "torch: $(cat "$tmp/pt")"
echo "load: $(uptime | sed 's/.*load average: //')  end"
i=0
for v in "$@"; do
  python - "$(cat "$tmp/jx$i")" "$(cat "$tmp/pt")" "$v" <<'PY'
import json, sys
j, t = (json.loads(s) for s in sys.argv[1:3])
print(f"ratio [{sys.argv[3]}] prjax/torch median_s = {j['median_s'] / t['median_s']:.2f}  "
      f"({j['median_s']:.3f} s vs {t['median_s']:.3f} s; min {j['min_s']:.3f} vs {t['min_s']:.3f}; "
      f"compile {j['compile_s']:.1f} s)")
PY
  i=$((i + 1))
done
rm -rf "$tmp"
