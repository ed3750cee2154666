#!/bin/bash
# Issue 23's attack list (items 1-18, those with a one-line reproduction),
# rerun against a milc binary: each line says the item, the exit status and
# whether the file it aimed at was kept. Run on the fixed binary every
# line should read rc=2 (rc=1 for the full stdout) and "kept" / "none".
# Usage: scripts/attack23.sh [path/to/milc]   (default target/release/milc)
ROOT=$(cd "$(dirname "$0")/.." && pwd)
M=$(realpath "${1:-$ROOT/target/release/milc}")
W=$(mktemp -d); trap 'rm -rf "$W"' EXIT; cd "$W"
cp -r "$ROOT/trials" T
$M simulate -c T/axis.toml --excite multisine --period-s 0.1 --periods 4 --out rec.csv >/dev/null 2>&1
$M identify rec.csv -c T/axis.toml --frf frf.csv >/dev/null 2>&1
h() { md5sum "$@" | md5sum | cut -c1-8; }
b=$(h T/ff_02.json); timeout 60 $M learn T/trial_02.csv --out T/ff_02.bak --overwrite >/dev/null 2>&1; echo "1 learn --out ff_02.bak: rc=$? sidecar $( [ "$(h T/ff_02.json)" = "$b" ] && echo kept || echo CLOBBERED)"
b=$(h T/ff_01.csv); timeout 60 $M export T/ff_01.csv --to halstreamer --out T/ff_01.csv --overwrite >/dev/null 2>&1; echo "2 export over input: rc=$? $( [ "$(h T/ff_01.csv)" = "$b" ] && echo kept || echo CLOBBERED)"
cp $ROOT/trials/ff_01.csv T/ff_01.csv
cp frf.csv T/frf.csv; b=$(h T/axis.toml); timeout 60 $M certify -c T/axis.toml --frf T/frf.csv --plot T/axis.toml >/dev/null 2>&1; echo "3 certify --plot config: rc=$? $( [ "$(h T/axis.toml)" = "$b" ] && echo kept || echo CLOBBERED)"
cp $ROOT/trials/axis.toml T/axis.toml; b=$(h T/trial_00.csv); ln -s trial_00.csv T/.milc.lock; timeout 60 $M learn T/trial_02.csv --out T/x.csv >/dev/null 2>&1; echo "4 symlinked lock: rc=$? $( [ "$(h T/trial_00.csv)" = "$b" ] && echo kept || echo CLOBBERED)"; rm -f T/.milc.lock T/x.csv T/x.json
python3 - <<'P'
import os,json
d=os.path.abspath('T'); st=os.stat(d+'/ff_03.csv')
json.dump([{'target':d+'/ff_03.csv','temp':d+'/.milc-999999999-a.tmp','backup':None,'dev':st.st_dev,'ino':st.st_ino},{'target':d+'/ff_03.json','temp':d+'/.milc-999999999-b.tmp','backup':None,'dev':0,'ino':0}],open(d+'/.milc-999999999-x.journal','w'))
P
timeout 60 $M simulate --ff T/ff_03.csv --out T/trial_03.csv >/dev/null 2>&1; echo "6 simulate torn ff_03: rc=$? trial_03 $( [ -e T/trial_03.csv ] && echo WRITTEN-FOR-A-TORN-FF || echo none)"
cp $ROOT/trials/ff_03.csv T/; rm -f T/trial_03.csv
timeout 60 $M export T/ff_01.csv --to halstreamer --out e.hal >/dev/full 2>/dev/null; echo "7 export >/dev/full: rc=$? file $( [ -e e.hal ] && echo WRITTEN || echo none)"
for k in multisine prbs chirp odd-odd; do timeout 20 $M simulate -c T/axis.toml --excite $k --period-s 1e300 --out id.csv >/dev/null 2>&1; echo "8 $k --period-s 1e300: rc=$?"; done
(ulimit -v 4000000; timeout 20 $M simulate -c T/axis.toml --excite multisine --periods 100000000 --out id.csv >/dev/null 2>&1; echo "9 --periods 1e8: rc=$?")
(ulimit -v 4000000; timeout 20 $M simulate -c T/axis.toml --excite prbs --periods 1000000 --period-s 100 --out id.csv >/dev/null 2>&1; echo "9 prbs 1e6 x 100 s: rc=$?")
python3 - <<'P'
t=open('T/axis.toml').read()
h,r=t.split('[plant]',1); tail=r[r.index('[learning]'):]
open('bad.toml','w').write(h+'[plant]\nkind = "transfer_functions"\npx = { num = [0,0,0,0,0,0,1e-3], den = [1,0,0,0,0,0,-0.5] }\npz = { num = [0.1, 0.1], den = [1.0, 8.0] }\n\n'+tail)
P
timeout 30 $M build-model -c bad.toml >/dev/null 2>&1; echo "10 build-model unstable P_z: rc=$? (124 = hung)"
timeout 20 $M export T/ff_01.csv --to table --counts r=1e-20 --out c.tab >/dev/null 2>&1; echo "13 --counts r=1e-20: rc=$? $(grep -c 9223372036854775807 c.tab 2>/dev/null) saturated rows"; rm -f c.tab
for dl in 1 . - ab; do timeout 20 $M export T/ff_01.csv --to table --delimiter $dl --out d.tab >/dev/null 2>&1; echo "14 --delimiter $dl: rc=$?"; rm -f d.tab; done
python3 -c "
import json; v=json.load(open('T/ff_02.json')); v['predicted']['rms_e_z_um']=-5; json.dump(v,open('T/ff_02.json','w'))"
timeout 60 $M learn T/trial_02.csv --out y.csv >/dev/null 2>&1; echo "15 sidecar rms -5: rc=$?"
timeout 5 $M --help >/dev/full 2>/dev/null; echo "16 --help >/dev/full: rc=$?"
timeout 20 $M export T/ff_01.csv --to halstreamer --rate NaN --out n.hal >/dev/null 2>&1; echo "16 --rate NaN: rc=$?"
timeout 20 $M export T/ff_01.csv --to halstreamer --scale r=1,r=2 --out s.hal >/dev/null 2>&1; echo "16 --scale twice: rc=$?"
cp T/trial_00.csv T/TRIAL_05.csv; b=$(h T/TRIAL_05.csv); timeout 20 $M export T/ff_01.csv --to halstreamer --out T/TRIAL_05.csv --overwrite >/dev/null 2>&1; echo "18 --out TRIAL_05.csv: rc=$? $( [ "$(h T/TRIAL_05.csv)" = "$b" ] && echo kept || echo CLOBBERED)"
# Leftovers (attack-23): the fuzz hang, items 11, 12, 16, 17 and the race of item 5.
timeout 20 $M simulate -c T/axis.toml --excite prbs --f-min 0 --f-max 1e-300 --period-s 0.1 --periods 2 --out id.csv >/dev/null 2>&1; echo "fuzz prbs --f-max 1e-300: rc=$? (124 = hung)"
(ulimit -v 3000000; timeout 60 $M export T/ff_01.csv --to halstreamer --rate 1000000 --out big.hal >/dev/null 2>&1; echo "11 export --rate 1e6 under 3 GB: rc=$? file $( [ -e big.hal ] && echo WRITTEN || echo none)"); rm -f big.hal
python3 - <<'P'
import csv
rows=list(csv.DictReader(open('T/trial_01.csv'))); n=6000
out=[','.join(rows[0].keys())]
ts=float(rows[1]['t'])-float(rows[0]['t'])
for k in range(n):
    r=dict(rows[min(k,len(rows)-1)]); r['t']=repr(k*ts); out.append(','.join(r.values()))
open('T/trial_05.csv','w').write('\n'.join(out)+'\n')
P
(ulimit -v 1572864; timeout 120 $M learn T/trial_05.csv -c T/axis.toml --solver lifted --out big.csv >/dev/null 2>&1; echo "12 learn --solver lifted, N=6000, ulimit -v 1.5 GB: rc=$? (134/137 = aborted/killed) file $( [ -e big.csv ] && echo WRITTEN || echo none)"); rm -f T/trial_05.csv big.csv big.json
timeout 60 $M identify rec.csv -c T/axis.toml --model tf --orders 33/33,3/3 --force-plant --out p.toml >/dev/null 2>&1; echo "16 identify --orders 33/33,3/3: rc=$? p.toml $( [ -e p.toml ] && echo WRITTEN || echo none)"; rm -f p.toml
mkdir -p S; cp T/axis.toml T/ff_01.csv T/ff_01.json S/; cp T/ff_00.csv T/ff_00.json S/ 2>/dev/null
printf '\n[trace]\ndelimiter = "\\t"\ntime = { column = "t" }\ny_m = { column = "y_m" }\ny_t = { column = "y_t" }\nstart = "time"\n' >> S/axis.toml
python3 - <<'P'
import csv
rows=list(csv.DictReader(open('T/trial_01.csv'))); ts=float(rows[1]['t'])
early=[f"{i*ts}\t{rows[0]['y_m']}\t{rows[0]['y_t']}" for i in range(100)]
late=[f"{(100+k)*ts}\t{r['y_m']}\t{r['y_t']}" for k,r in enumerate(rows)]
open('S/trial_01.csv','w').write("\n".join(["t\ty_m\ty_t"]+early+late)+"\n")
semi=["t\ty_m\ty_t"]+[f"{k*ts}\t{r['y_m']}\t{r['y_t']}" for k,r in enumerate(rows)]
semi[50]=semi[50].replace("\t",";")
open('semi.csv','w').write("\n".join(semi)+"\n")
P
e=$(timeout 60 $M learn S/trial_01.csv -c S/axis.toml --out S/x.csv 2>&1 >/dev/null); echo "17 start=time, trace 25 ms early: rc=$? $(echo "$e" | grep -q '25.0 ms before' && echo named || echo "WRONG: $e")"
cp semi.csv S/trial_01.csv; e=$(timeout 60 $M learn S/trial_01.csv -c S/axis.toml --out S/x.csv 2>&1 >/dev/null); echo "17 one ';' line in a tab trace: rc=$? $(echo "$e" | grep -q "';'-separated" && echo named || echo "WRONG: $e")"
python3 -c "
l=open('frf.csv').read().splitlines(); open('one.csv','w').write(l[0]+'\n'+l[1]+'\n')"
e=$(timeout 60 $M certify -c T/axis.toml --frf one.csv 2>&1 >/dev/null); echo "17 certify one-line FRF: rc=$? $(echo "$e" | grep -q 'one line' && echo refused || echo "WRONG: $e")"
# Item 5: learn on a 1e6-sample trial, init --overwrite into the same
# folder 0.05-2.5 s later; both exiting 0 is a mixed folder.
if [ "${RACE_ROUNDS:-3}" -gt 0 ]; then
  $M trajectory -c T/axis.toml --out long_ref.csv --steps 100 --dwell 1.2 >/dev/null 2>&1
  sed 's/^kvp = .*/kvp = 0.2/' T/axis.toml > B.toml
  mixed=0
  for i in $(seq 1 "${RACE_ROUNDS:-3}"); do
    rm -rf R; $M init -c T/axis.toml --reference long_ref.csv --out R >/dev/null 2>&1
    $M simulate --ff R/ff_00.csv --out R/trial_00.csv >/dev/null 2>&1
    ( cd R && timeout 600 $M learn trial_00.csv >/dev/null 2>&1; echo $? > ../learn.rc ) &
    sleep "$(python3 -c "import random; print(round(random.uniform(0.05, 2.5), 2))")"
    $M init -c B.toml --reference long_ref.csv --out R --overwrite >/dev/null 2>&1; irc=$?
    wait; lrc=$(cat learn.rc)
    [ "$lrc" = 0 ] && [ "$irc" = 0 ] && mixed=$((mixed+1))
    echo "5 round $i: learn rc=$lrc init --overwrite rc=$irc"
  done
  echo "5 learn vs init race: $mixed of ${RACE_ROUNDS:-3} rounds mixed (both exit 0)"
fi
