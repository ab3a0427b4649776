#!/usr/bin/env bash
# One full round of the station's REST API with curl (docs/api.md): import the station,
# calibrate the flexible and the stationary sensors, post a product, import its CMM result,
# read the dashboard. Runs against a fresh store and its own server; needs curl, jq, python3.
#
#   scripts/curl_round.sh [WORKDIR]      (default: a new temporary folder)
#
# The inputs come from the simulated cell (`hvi sim export`); a real cell's bridge posts the
# same bodies. Environment: DATABASE_URL (default: sqlite in WORKDIR), PORT (default 8011),
# IMAGE_SCALE (default 1.0: the cameras' full resolution).
set -euo pipefail
HERE=$(cd "$(dirname "$0")/.." && pwd)
W=${1:-$(mktemp -d)}
mkdir -p "$W"
export PATH="$HERE/.venv/bin:$PATH"
export DATABASE_URL=${DATABASE_URL:-sqlite:///$W/round.db}
PORT=${PORT:-8011}
API=http://127.0.0.1:$PORT/api/v1
say() { printf '\n# %s\n' "$*"; }

say "simulated cell: one calibration set and one product (hvi sim export)"
hvi sim export "$W/cell" --products 1 --image-scale "${IMAGE_SCALE:-1.0}" > /dev/null
hvi migrate
ADMIN=$(hvi keys create --role admin 2>/dev/null); TECH=$(hvi keys create --role technician 2>/dev/null)
PLC=$(hvi keys create --role plc 2>/dev/null);     QUAL=$(hvi keys create --role quality 2>/dev/null)
hvi serve --port "$PORT" > "$W/serve.log" 2>&1 &
SERVER=$!
trap 'kill $SERVER 2>/dev/null || true' EXIT
# Ready when it answers health: at most 180 s (a loaded machine imports slowly), and not
# past the server's exit.
READY_BY=$((SECONDS + 180))
until curl -sf --max-time 10 "$API/health" > /dev/null; do
  kill -0 $SERVER 2>/dev/null || { echo "hvi serve exited: see $W/serve.log" >&2; exit 1; }
  [ $SECONDS -lt $READY_BY ] || { echo "no health answer within 180 s" >&2; exit 1; }
  sleep 0.2
done
curl -sf "$API/health" | jq -c .

say "the station"
curl -sf -X POST "$API/stations" -H "X-API-Key: $ADMIN" -H 'Content-Type: application/yaml' \
     --data-binary @"$HERE/backend/station/cells/paper_cell.yaml" \
  | jq -c '{name, sensors: (.sensors | length), points: (.points | length)}'

say "the flexible sensor: a session, its sphere scans, solve, activate"
S=$(curl -sf -X POST "$API/stations/paper_cell/calibration-sessions" -H "X-API-Key: $TECH" \
     -H 'Content-Type: application/json' -d '{"kind": "flexible"}' | jq .id)
for k in $(jq '.scans | keys[]' "$W/cell/flexible.json"); do
  jq -c ".scans[$k]" "$W/cell/flexible.json" \
  | curl -sf -X POST "$API/calibration-sessions/$S/sphere-scans" -H "X-API-Key: $TECH" \
         -H 'Content-Type: application/json' --data-binary @- > /dev/null
done
curl -sf -X POST "$API/calibration-sessions/$S/solve" -H "X-API-Key: $TECH" > "$W/flexible.out"
jq -c '.[0] | {id, kind, residual_rms, warnings}' "$W/flexible.out"
curl -sf -X POST "$API/calibrations/$(jq '.[0].id' "$W/flexible.out")/activate" \
     -H "X-API-Key: $TECH" -H 'Content-Type: application/json' -d '{"why": "commissioning"}' \
  | jq -c '{action, activated_id, who, why}'

say "the stationary sensors: one target capture each (both images), solve, activate"
S=$(curl -sf -X POST "$API/stations/paper_cell/calibration-sessions" -H "X-API-Key: $TECH" \
     -H 'Content-Type: application/json' -d '{"kind": "stationary"}' | jq .id)
for f in "$W"/cell/stationary/S??.json; do
  python3 - "$f" <<'PY' \
  | curl -sf -X POST "$API/calibration-sessions/$S/target-captures" -H "X-API-Key: $TECH" \
         -H 'Content-Type: application/json' --data-binary @- > /dev/null
import base64, json, pathlib, sys
f = pathlib.Path(sys.argv[1])
d = json.loads(f.read_text())
def side(s):
    image = base64.b64encode((f.parent / s["image"]).read_bytes()).decode()
    return {"image_base64": image, "K": s["K"], "dist": s["dist"]}
print(json.dumps({"sensor": f.stem, "T_base_flange": d["T_base_flange"],
                  "flex": side(d["flex"]), "stationary": side(d["stationary"])}))
PY
done
curl -sf -X POST "$API/calibration-sessions/$S/solve" -H "X-API-Key: $TECH" > "$W/stationary.out"
jq -c '{calibrations: length, ids: [.[].id]}' "$W/stationary.out"
for id in $(jq '.[].id' "$W/stationary.out"); do
  curl -sf -X POST "$API/calibrations/$id/activate" -H "X-API-Key: $TECH" \
       -H 'Content-Type: application/json' -d '{"why": "commissioning"}' > /dev/null
done

say "the line posts a product (idempotent: the replay answers the same)"
jq '{station: "paper_cell", cycle: 1, readings}' "$W/cell/products/P0001.json" > "$W/product.json"
for _ in 1 2; do
  curl -sf -X POST "$API/products/P0001/measurements" -H "X-API-Key: $PLC" \
       -H 'Idempotency-Key: P0001-1' -H 'Content-Type: application/json' \
       --data-binary @"$W/product.json" \
    | jq -c '{serial, cycle, ok, points: (.points | length), nok: ([.points[] | select(.ok | not)] | length)}'
done

say "its CMM result (CSV), then the dashboard"
jq -r '"serial,point,x,y,z",
       (.cmm_mm | to_entries[] | [.key, (.value[] | tostring)] | "P0001," + join(","))' \
   "$W/cell/products/P0001_cmm.json" > "$W/P0001.csv"
curl -sf -X POST "$API/stations/paper_cell/cmm-results?format=csv" -H "X-API-Key: $QUAL" \
     -H 'Content-Type: text/plain' --data-binary @"$W/P0001.csv" | jq -c .
curl -sf "$API/dashboards/paper_cell/correlation" -H "X-API-Key: $QUAL" \
  | jq -c '{products, vectors: (.per_vector | length), first: .per_vector[0]}'
curl -sf "$API/dashboards/paper_cell/points" -H "X-API-Key: $QUAL" \
  | jq -c '{points: (.data | length), first: .data[0].axes[0]}'
say "round complete"
