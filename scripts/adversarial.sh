#!/usr/bin/env bash
# Adversarial sweep of the fluxcal command line (issue 15): hostile paths,
# devices, FIFOs, symlinks, hard links, standard input named twice, odd and
# huge numbers, duplicated flags, negative/zero/NaN option values, malformed
# calibration files (their layout block included), truncated CSVs, BOMs,
# CRLF, NUL bytes, 1 MiB+ lines, apply --digits, export --precision, fit --se.
#
# Every case checks: no panic (no "panicked" on stderr, no exit code 101 or
# 134, no crash by a signal), no time-out, the expected exit code (0 success,
# 1 failure while running, 2 usage error), a word the message must contain
# (the file, the line, the flag), and that no input file changed (their
# checksums before and after each case). Memory is capped per case (4 GB of
# address space), so unbounded growth shows as a failure, not a hung machine.
#
# Usage: scripts/adversarial.sh [path/to/fluxcal]   (default target/release/fluxcal)
# Prints one line per failing case and the counts; exits 1 if any failed.
set -u
BIN=$(realpath "${1:-target/release/fluxcal}")
W=$(mktemp -d /tmp/fluxcal-adversarial-XXXXXX)
trap 'rm -rf "$W"' EXIT
cd "$W" || exit 1

total=0
failed=0
declare -A why

# ---------------------------------------------------------------- fixtures
"$BIN" simulate --strategy random -n 400 -o rnd.csv 2>/dev/null
"$BIN" fit rnd.csv --model linear -o cal.json >/dev/null 2>&1
"$BIN" fit rnd.csv --model poly3 --folds 0 -o cal3.json >/dev/null 2>&1
"$BIN" simulate --strategy symmetric --raw --step 90 -o raw.csv 2>/dev/null
"$BIN" simulate --strategy coil -o coil.csv 2>/dev/null
"$BIN" simulate --strategy random -n 2000 --temp-range 20,40 -o warm.csv 2>/dev/null
"$BIN" fit warm.csv --model linear --temp-col T -o calT.json >/dev/null 2>&1 || echo "fixture calT.json failed"
cut -d, -f1-4 rnd.csv >vec.csv
cut -d, -f1,5 rnd.csv >scal.csv
cp cal.json keep.json
echo "victim, must survive" >victim.txt
ln rnd.csv hard.csv
ln -s rnd.csv soft.csv
mkdir adir
mkfifo fifo
echo old >old.csv
chmod 600 old.csv

body=$(tail -n +2 rnd.csv)
row=$(sed -n 2p rnd.csv)
hdr=$(head -1 rnd.csv)
w() { printf '%b' "$2" >"$1"; }
w empty.csv ''
w header_only.csv "$hdr\n"
w no_newline.csv "$hdr\n$row"
w one_row.csv "$hdr\n$row\n"
printf '\xef\xbb\xbf%s\n%s\n' "$hdr" "$body" >bom.csv
sed 's/$/\r/' rnd.csv >crlf.csv
tr '\n' '\r' <rnd.csv >cr_only.csv
{ echo "$hdr"; echo "$body" | head -50; printf '1,2,\0,4,5\n'; echo "$body" | tail -50; } >nul.csv
printf 'x,y\0,z,f\n1,2,3,4\n' >nul_header.csv
{ echo "$hdr"; echo "$body" | head -3; printf '%s' "${row%,*},"; } >truncated.csv
{ echo "$hdr"; echo "$body" | head -100; echo '5.0,"15476,-34607'; } >open_quote.csv
{ echo "$hdr"; echo "$body" | head -100; echo '5.0,1,2'; } >short_row.csv
{ echo "$hdr"; echo "$body" | head -100; echo '5.0,1,2,3,4,5,6'; } >long_row.csv
{ echo "t,x,x,z,f"; echo "$body"; } >dup_header.csv
{ echo ",,,,"; echo "$body"; } >blank_header.csv
for v in NaN inf -inf 1e309 0x10 '1,5' '' ' ' 1e-320 -0; do :; done
{ echo "$hdr"; echo "$body" | head -100; echo '5.0,NaN,1,2,48000'; } >nan.csv
{ echo "$hdr"; echo "$body" | head -100; echo '5.0,inf,1,2,48000'; } >inf.csv
{ echo "$hdr"; echo "$body" | head -100; echo '5.0,1e309,1,2,48000'; } >e309.csv
{ echo "$hdr"; echo "$body" | head -100; printf '5.0,1%0200000d,1,2,48000\n' 0; } >digits.csv
{ echo "$hdr"; echo "$body" | head -100; echo '5.0,0x10,1,2,48000'; } >hex.csv
{ echo "$hdr"; echo "$body" | head -100; echo '5.0,1,2,3,-48000'; } >negf.csv
{ echo "$hdr"; echo "$body" | head -100; echo '5.0,1,2,3,0'; } >zerof.csv
{ echo "$hdr"; for i in $(seq 1 200); do echo "$i,1e300,1e300,1e300,48000"; done; } >huge_values.csv
{ echo "$hdr"; for i in $(seq 1 200); do echo "$i,0,0,0,48000"; done; } >zeros.csv
{ echo "$hdr"; for i in $(seq 1 200); do echo "$row"; done; } >same_rows.csv
{ echo "$hdr"; for i in $(seq 1 200); do echo "$i,1e-320,2e-320,3e-320,1e-320"; done; } >subnormal.csv
{ echo "$hdr"; for i in $(seq 1 500); do echo "$i,$((i % 7)),$((i % 5)),0,48000"; done; } >plane.csv
{ echo "$hdr"; for i in $(seq 1 5000); do echo "a,b,c,d,e"; done; } >all_bad.csv
{ echo "$hdr"; echo "$body"; head -c $((2 << 20)) /dev/zero | tr '\0' '1'; echo; } >long_line.csv
# Just over the limit: refused as long or as malformed, naming the line.
{ echo "$hdr"; echo "$body"; head -c $(((1 << 20) + 10)) /dev/zero | tr '\0' '1'; echo; } >over_line.csv
{ head -c $((2 << 20)) /dev/zero | tr '\0' 'x'; echo; echo "$body"; } >long_header.csv
{ seq -s, 1 100000; echo "$body" | head -3; } >wide_header.csv
printf '\xff\xfex\0,\0y\0\n\0' >utf16.csv
printf 'x,y,z,f\n\xe9,2,3,4\n' >latin1.csv
{ printf 'logger v2\r\nserial 7\r\n'; cat rnd.csv; } >preamble.csv
head -c 3000 rnd.csv >cut.csv

# ------------------------------------------------------- calibration files
py() { python3 -c "$1"; }
edit() { # edit NAME PYTHON-EXPRESSION-ON-c
    py "import json; c=json.load(open('cal.json')); $2; open('$1','w').write(json.dumps(c))"
}
edit k0_zero.json "c['params']['k'][0][0]=0"
edit gamma90.json "c['params']['gamma_deg']=90"
edit angles_huge.json "c['params']['alpha_deg']=1e6"
edit offset_model.json "c['model']='offset'"
edit version99.json "c['version']=99"
edit version_str.json "c['version']='1'"
edit format_bad.json "c['format']='other'"
edit no_params.json "del c['params']"
edit unknown_field.json "c['extra']=1"
edit units_inject.json "c['units']='nT */ int injected = 1; /*'"
edit units_newline.json "c['units']='nT\nfn injected() {}'"
edit units_bogus.json "c['units']='furlongs'"
edit corr_short.json "c['uncertainty']['correlation']=c['uncertainty']['correlation'][:2]"
edit names_short.json "c['uncertainty']['names']=c['uncertainty']['names'][:2]"
edit neg_scale.json "c['params']['k'][1][0]=-1"
edit k_empty.json "c['params']['k'][2]=[]"
edit offset_nan.json "c['params']['offset'][0]=float('nan')"
edit model_bogus.json "c['model']='poly9'"
edit cov_v1.json "c['covariates']=[]"
sed 's/0.9580480376484796/1e999/' cal.json >k_inf.json
head -c 2000 cal.json >cal_truncated.json
printf '\xef\xbb\xbf' | cat - cal.json >cal_bom.json
w cal_empty.json ''
w cal_obj.json '{}'
w cal_arr.json '[]'
w cal_null.json 'null'
w cal_nul.json '{"format":"fluxcal-calibration"\0}'
py "open('cal_deep.json','w').write('{\"format\":\"fluxcal-calibration\",\"version\":1,\"x\":'+'['*100000)"
py "open('cal_array.json','w').write('{\"format\":\"fluxcal-calibration\",\"version\":1,\"x\":['+'0,'*4000000+'0]}')"
py "open('cal_big.json','w').write(open('cal.json').read()+' '*(17<<20))"
py "open('cal_dupkey.json','w').write(open('cal.json').read().replace('\"model\": \"linear\",','\"model\": \"linear\", \"model\": \"poly3\",',1))"
# The layout block (columns, reference, preamble the fit read) and the
# covariates: contradictions inside the file are refused on read.
L="c['layout']"
edit l_ref_is_col.json "$L['reference_column']='x'"
edit l_cols_ref.json "$L['columns']=['x','y','f']"
edit l_refcols_col.json "del $L['reference_column']; $L['reference_columns']=['f','t','x']"
edit l_two_refs.json "$L['field']=48000"
edit l_dup_cols.json "$L['columns']=['x','y','x']"
edit l_empty_col.json "$L['columns']=['x','','z']"
edit l_wmm_bad.json "del $L['reference_column']; $L['wmm']='garbage'"
edit l_wmm_lat.json "del $L['reference_column']; $L['wmm']='91,0,0,2025-01-01'"
edit l_wmm_date.json "del $L['reference_column']; $L['wmm']='0,0,0,2099-01-01'"
edit l_wmm_long.json "del $L['reference_column']; $L['wmm']='1,'*100000"
edit l_wmm_inject.json "del $L['reference_column']; $L['wmm']='0,0,0,2025-01-01 */ int injected = 1; /*'"
edit l_wmm_south.json "del $L['reference_column']; $L['wmm']='-32.89,-68.84,750,2025-08-17'"
edit l_field_neg.json "del $L['reference_column']; $L['field']=-5"
edit l_field_huge.json "del $L['reference_column']; $L['field']=1e308"
edit l_skip_huge.json "$L['skip_lines']=18446744073709551615"
edit l_skip_over.json "$L['skip_lines']=18446744073709551616"
edit l_skip_neg.json "$L['skip_lines']=-1"
edit l_unknown.json "$L['bogus']=1"
edit l_long_name.json "$L['columns']=['a'*(2<<20),'y','z']"
edit l_nul_name.json "$L['columns']=['x\\u0000\\u001b[31m','y','z']"
edit l_inject_name.json "$L['columns']=['x\\nfn injected() {}','y','z */ int injected = 1; /*']"
editT() { py "import json; c=json.load(open('calT.json')); $2; open('$1','w').write(json.dumps(c))"; }
editT lT_col_is_cov.json "c['layout']['columns']=['x','y','T']"
editT lT_ref_is_cov.json "c['layout']['reference_column']='T'"
editT lT_inject_cov.json "c['covariates'][0]['column']='T */ int injected = 1; /*\\nfn injected() {}'"
"$BIN" simulate --strategy random -n 300 --temp-range 60,70 -o hot.csv 2>/dev/null
"$BIN" fit coil.csv --ref-cols bx,by,bz -o calV.json >/dev/null 2>&1 || echo "fixture calV.json failed"
cut -d, -f1-4,6-9 coil.csv >coil_nof.csv
hdr_wide=$(seq -s, 1 100000)
{ echo "$hdr_wide"; echo "$body" | head -3; } >wide_names.csv
{ echo "$hdr"; echo "$body" | head -60; echo "5.0,1e300,1,2,48000"; } >one_huge.csv
"$BIN" simulate --strategy random -n 15 -o tiny15.csv 2>/dev/null
"$BIN" simulate --strategy random -n 30 -o tiny30.csv 2>/dev/null

protected=(vec.csv scal.csv rnd.csv cal.json cal3.json raw.csv coil.csv warm.csv calT.json calV.json hot.csv coil_nof.csv keep.json victim.txt hard.csv old.csv)
sums() { sha256sum "${protected[@]}" 2>&1; stat -c '%n %a %h %F' "${protected[@]}" soft.csv /dev/null /dev/full 2>&1; }
baseline=$(sums)

# c WANT WORD CMD: WANT is 0, 1, 2, F (1 or 2) or A (any clean exit);
# WORD must appear on stderr (or stdout) when not empty; CMD is shell text
# in which $F is the binary.
F=$BIN
c() {
    local want=$1 word=$2 cmd=$3
    total=$((total + 1))
    (
        ulimit -v 4000000
        F="$BIN" timeout 60 bash -c "$cmd"
    ) >"$W/.out" 2>"$W/.err"
    local rc=$?
    local err
    err=$(head -c 20000 "$W/.err" | tr -d '\0')
    local bad=""
    if grep -q panicked "$W/.err" || [ $rc -eq 101 ] || [ $rc -eq 134 ] || { [ $rc -gt 128 ] && [ $rc -ne 141 ]; }; then
        bad="panic/crash rc=$rc"
    elif [ $rc -eq 124 ]; then
        bad="timeout"
    else
        case $want in
        0 | 1 | 2) [ $rc -eq "$want" ] || bad="rc=$rc, want $want" ;;
        F) [ $rc -eq 1 ] || [ $rc -eq 2 ] || bad="rc=$rc, want 1 or 2" ;;
        A) [ $rc -le 2 ] || bad="rc=$rc" ;;
        esac
        if [ -z "$bad" ] && [ -n "$word" ] && ! grep -qF -- "$word" "$W/.err" "$W/.out"; then
            bad="no '$word' in the message"
        fi
    fi
    local now
    now=$(sums)
    if [ -z "$bad" ] && [ "$now" != "$baseline" ]; then
        bad="an input changed: $(diff <(echo "$baseline") <(echo "$now") | head -4 | tr '\n' ' ')"
    fi
    if [ $rc -eq 2 ] && [ "$want" = 1 ] && [ -z "$bad" ]; then :; fi
    if [ -n "$bad" ]; then
        failed=$((failed + 1))
        why[$total]="$bad"
        echo "FAIL #$total [$bad] $cmd"
        echo "     $(echo "$err" | head -3 | cut -c1-300)"
        # Restore what a failed case may have damaged, so later cases test
        # their own behaviour.
        cp keep.json cal.json 2>/dev/null
        baseline=$(sums)
    fi
    rm -f o.csv o2.csv m.csv t.json c.json
    rm -rf rep
}

# ------------------------------------------------------------------ paths
c 1 nonexist.csv '$F fit nonexist.csv'
c 1 adir '$F fit adir'
c 1 /dev/null '$F fit /dev/null'
c 1 "line 1" '$F fit /dev/zero'
c 1 /dev/full '$F fit /dev/full'
c 1 "No space" '$F apply cal.json rnd.csv -o /dev/full'
c 0 "" '$F apply cal.json rnd.csv -o /dev/null'
# An output that is an input is refused before anything is written (exit 1).
c 1 "also an input" '$F apply cal.json rnd.csv -o rnd.csv'
c 1 "also an input" '$F apply cal.json rnd.csv -o ./rnd.csv'
c 1 "also an input" '$F apply cal.json rnd.csv -o hard.csv'
c 1 "also an input" '$F apply cal.json rnd.csv -o soft.csv'
c 1 "standard input" '$F apply cal.json - -o rnd.csv < rnd.csv'
c 1 "standard input" '$F apply cal.json - -o hard.csv < rnd.csv'
c 1 "also an input" '$F apply cal.json rnd.csv -o cal.json'
c 1 "cal.json:1" '$F apply cal.json cal.json -o o.csv'
c 1 nodir '$F apply cal.json rnd.csv -o nodir/o.csv'
c 1 adir '$F apply cal.json rnd.csv -o adir'
c F "" '$F apply cal.json rnd.csv -o ""'
c 0 "" '(cat fifo > /dev/null &); $F apply cal.json rnd.csv -o fifo'
c 0 "" '(cat rnd.csv > fifo &); $F eval cal.json fifo'
c 2 "twice" '$F eval - - < rnd.csv'
c 2 "twice" '$F apply - - -o o.csv < rnd.csv'
c 2 "twice" '$F report - - --out rep < rnd.csv'
c 0 "" '$F eval cal.json - < rnd.csv'
c 0 "" '$F eval - rnd.csv < cal.json'
c 1 "<stdin>" '$F fit - < /dev/null'
c 1 "also an input" '$F fit rnd.csv -o rnd.csv'
c 1 "also an input" '$F fit rnd.csv -o hard.csv'
c 1 "standard input" '$F fit - -o soft.csv < rnd.csv'
c 1 "same file" '$F simulate -o old.csv --truth old.csv'
c 1 "same file" '$F simulate -o old.csv --truth ./old.csv'
c 1 nodir '$F simulate -o old.csv --truth nodir/t.json'
c 1 "also an input" '$F merge vec.csv scal.csv -o vec.csv'
c 1 "also an input" '$F merge vec.csv scal.csv -o scal.csv'
c 2 "twice" '$F merge - - -o m.csv < rnd.csv'
c 0 "" '$F merge vec.csv scal.csv -o m.csv'
c 0 "" '$F merge - scal.csv -o m.csv < vec.csv'
c 1 "" '$F report cal.json rnd.csv --out victim.txt'
c 0 "" '$F apply cal.json rnd.csv -o old.csv && test "$(stat -c %a old.csv)" = 600 && cp /dev/null o.csv && echo old > old.csv && chmod 600 old.csv'
c 0 "" 'ln -sf victim2.txt link.csv && $F apply cal.json rnd.csv -o link.csv && test -L link.csv; rm -f link.csv victim2.txt'
c 0 "" 'ln -s victim.txt .o.csv.tmp; $F apply cal.json rnd.csv -o o.csv; rm -f .o.csv.tmp'
c 0 "" '$F apply cal.json rnd.csv -o "$(printf "q%.0s" $(seq 255))" && rm -f qqqqqqqq*'
c 1 "" '$F apply cal.json rnd.csv -o "$(printf "q%.0s" $(seq 256))"'
# ------------------------------------------------------------ standard output
c 1 "standard output" '$F eval cal.json rnd.csv > /dev/full'
c 1 "standard output" '$F fit rnd.csv --json > /dev/full'
c 1 "standard output" '$F fit rnd.csv -o c.json > /dev/full; rc=$?; test ! -e c.json && exit $rc'
c 1 "" '$F --help > /dev/full'
c 1 "" '$F export cal.json --lang c > /dev/full'
c 1 "" '$F simulate -o - > /dev/full'
c 1 "" '$F apply cal.json rnd.csv -o - > /dev/full'
c A "" '$F apply cal.json rnd.csv -o - | head -1'
c 2 "" '$F fit rnd.csv -o - --json'
# -------------------------------------------------------------------- CSVs
c 1 empty.csv '$F fit empty.csv'
c 1 header_only.csv '$F fit header_only.csv'
c 1 no_newline.csv '$F fit no_newline.csv'
c 1 one_row.csv '$F fit one_row.csv'
c 0 "" '$F fit bom.csv'
c 0 "" '$F fit crlf.csv'
c A "" '$F fit cr_only.csv'
c 1 "nul.csv:" '$F fit nul.csv'
c 0 "skipped 1" '$F fit nul.csv --skip-bad'
c 1 nul_header.csv '$F fit nul_header.csv'
c 1 "truncated.csv" '$F fit truncated.csv'
c 1 "open_quote.csv:" '$F fit open_quote.csv'
c 1 "short_row.csv:" '$F fit short_row.csv'
c 1 "long_row.csv:" '$F fit long_row.csv'
c 1 "dup_header.csv" '$F fit dup_header.csv'
c 1 "dup_header.csv" '$F apply cal.json dup_header.csv -o o.csv'
c 1 "blank" '$F fit blank_header.csv'
c 1 "nan.csv:" '$F fit nan.csv'
c 1 "inf.csv:" '$F fit inf.csv'
c 1 "e309.csv:" '$F fit e309.csv'
c 1 "digits.csv:" '$F fit digits.csv'
c 1 "hex.csv:" '$F fit hex.csv'
c 1 "negf.csv:" '$F fit negf.csv'
c 1 "zerof.csv:" '$F fit zerof.csv'
c 1 "" '$F fit huge_values.csv'
c 1 "" '$F fit zeros.csv'
c 1 "" '$F fit same_rows.csv'
c F "" '$F fit subnormal.csv'
c 1 "plane" '$F fit plane.csv'
c 1 "all 5000 data rows" '$F fit all_bad.csv --skip-bad'
c 1 "all_bad.csv" '$F apply cal.json all_bad.csv --skip-bad -o o.csv'
c 1 "all 5000" '$F eval cal.json all_bad.csv --skip-bad'
c 1 "longer than" '$F fit long_line.csv'
c 1 "longer than" '$F apply cal.json long_line.csv -o o.csv'
c 1 "over_line.csv:402" '$F fit over_line.csv'
c 1 "over_line.csv:402" '$F apply cal.json over_line.csv -o o.csv'
c 1 "longer than" '$F fit long_header.csv'
c 1 "wide_header.csv" '$F fit wide_header.csv'
c 1 "utf16.csv" '$F fit utf16.csv'
c 1 "latin1.csv:" '$F fit latin1.csv'
c 1 "preamble.csv" '$F fit preamble.csv'
c 0 "" '$F fit preamble.csv --skip-lines 2'
c 1 "" '$F fit preamble.csv --skip-lines 100000'
c A "" '$F apply cal.json cut.csv -o o.csv'
c A "" '$F fit cut.csv'
c 1 "nan.csv:" '$F eval cal.json nan.csv'
c 1 "nan.csv:" '$F apply cal.json nan.csv -o o.csv'
c 0 "skipped 1" '$F apply cal.json nan.csv --skip-bad -o o.csv'
c 1 "" '$F eval cal.json huge_values.csv'
c 1 "huge_values.csv:2" '$F apply cal.json huge_values.csv -o o.csv'
c 1 "" '$F report cal.json nan.csv --out rep'
c 1 "rnd.csv" '$F merge rnd.csv scal.csv -o m.csv'
c 1 "empty.csv" '$F merge vec.csv empty.csv -o m.csv'
c 1 "" '$F merge vec.csv same_rows.csv -o m.csv'
c 1 "" '$F merge vec.csv vec.csv -o m.csv'
# ---------------------------------------------------------- option values
c 2 "--folds" '$F fit rnd.csv --folds -1'
c F "" '$F fit rnd.csv --folds 1'
c 2 "--folds" '$F fit rnd.csv --folds NaN'
c 2 "--folds" '$F fit rnd.csv --folds 99999999999999999999999'
c F "" '$F fit rnd.csv --folds 1000000'
c 2 "--field" '$F fit rnd.csv --field 0'
c 2 "--field" '$F fit rnd.csv --field -5'
c 2 "--field" '$F fit rnd.csv --field nan'
c 2 "--field" '$F fit rnd.csv --field inf'
c 2 "--field" '$F fit rnd.csv --field 1e400'
c 2 "--reject-sigma" '$F fit rnd.csv --reject-sigma 0'
c 2 "--reject-sigma" '$F fit rnd.csv --reject-sigma -3'
c 2 "--reject-sigma" '$F fit rnd.csv --reject-sigma nan'
c 2 "--reject-sigma" '$F fit rnd.csv --reject-sigma inf'
c 2 "--reject-sigma" '$F fit rnd.csv --reject-sigma 0.0001'
c 2 "--seed" '$F fit rnd.csv --seed -1'
c 2 "--seed" '$F fit rnd.csv --seed 18446744073709551616'
c 2 "--skip-lines" '$F fit rnd.csv --skip-lines -1'
c 1 "" '$F fit rnd.csv --skip-lines 18446744073709551615'
c 2 "--still-window" '$F fit raw.csv --detect-stationary --still-window 0'
c 2 "--still-window" '$F fit raw.csv --detect-stationary --still-window 1'
c 1 "" '$F fit raw.csv --detect-stationary --still-window 100000000'
c 2 "--min-still" '$F fit raw.csv --detect-stationary --min-still 0'
c 1 "--min-still" '$F fit raw.csv --detect-stationary --min-still 100000000'
c 2 "--still-threshold" '$F fit raw.csv --detect-stationary --still-threshold 0'
c 2 "--still-threshold" '$F fit raw.csv --detect-stationary --still-threshold nan'
c 2 "--still-threshold" '$F fit raw.csv --detect-stationary --still-threshold -1'
c 2 "--max-gap" '$F merge vec.csv scal.csv -o m.csv --max-gap -1'
c 2 "--max-gap" '$F merge vec.csv scal.csv -o m.csv --max-gap 0'
c 2 "--max-gap" '$F merge vec.csv scal.csv -o m.csv --max-gap nan'
c 2 "--lag" '$F merge vec.csv scal.csv -o m.csv --lag nan'
c 2 "--lag" '$F merge vec.csv scal.csv -o m.csv --lag inf'
c 0 "" '$F merge vec.csv scal.csv -o m.csv --lag -0.5'
c 2 "--time" '$F merge vec.csv scal.csv -o m.csv --time f'
c 2 "--scalar-col" '$F merge vec.csv scal.csv -o m.csv --scalar-col ""'
c 0 "" '$F fit rnd.csv --wmm -32.89,-68.84,750,2025-08-17'
c 2 "--wmm" '$F fit rnd.csv --wmm 91,0,0,2025-08-17'
c 2 "--wmm" '$F fit rnd.csv --wmm -91,0,0,2025-08-17'
c 2 "--wmm" '$F fit rnd.csv --wmm 0,0,0,2025-13-45'
c 2 "--wmm" '$F fit rnd.csv --wmm 0,0,1e400,2025-08-17'
c 2 "--wmm" '$F fit rnd.csv --wmm 0,0,0'
c 2 "--units" '$F fit rnd.csv --units furlongs'
c 2 "--model" '$F fit rnd.csv --model poly9'
c 2 "--model" '$F fit rnd.csv --model poly3,3'
c 2 "--orders" '$F fit rnd.csv --orders 9,9,9'
c 2 "--orders" '$F fit rnd.csv --orders -1,0,0'
c 2 "--orders" '$F fit rnd.csv --orders a,b,c'
c 2 "--orders" '$F fit rnd.csv --model poly3 --orders 3,3,1'
c 2 "--cols" '$F fit rnd.csv --cols ""'
c 2 "--cols" '$F fit rnd.csv --cols ,,'
c 2 "--cols" '$F fit rnd.csv --cols x,y,z,w'
c 2 "'x'" '$F fit rnd.csv --cols x,y,x'
c 2 "'x'" '$F apply cal.json rnd.csv --cols x,x,y -o o.csv'
c 2 "--ref-col" '$F fit rnd.csv --ref-col ""'
c 2 "--ref-col" '$F fit rnd.csv --ref-col x'
c 2 "--mag-col" '$F apply cal.json rnd.csv --mag-col "" -o o.csv'
c 2 "--mag-col" '$F apply cal.json rnd.csv --mag-col y -o o.csv'
c 1 "'f'" '$F apply cal.json rnd.csv --mag-col f -o o.csv'
c 0 "" '$F fit warm.csv --temp-col T'
c 2 "--temp-col" '$F fit warm.csv --temp-col x'
c 2 "--time-col" '$F fit warm.csv --temp-col T --time-col T'
c 2 "--temp-order" '$F fit warm.csv --temp-col T --temp-order -1'
c 2 "--temp-order" '$F fit warm.csv --temp-col T --temp-order 4'
c 2 "--temp-terms" '$F fit warm.csv --temp-col T --temp-terms bogus'
c 2 "--temp-col" '$F fit rnd.csv --temp-order 2'
c 2 "--se" '$F fit rnd.csv --se bogus'
c 2 "--ref-cols" '$F fit coil.csv --ref-cols bx,bx,by'
c 2 "--ref-cols" '$F fit coil.csv --ref-cols x,by,bz'
c 2 "--average-by" '$F fit rnd.csv --average-by x'
c 2 "--still-threshold" '$F fit rnd.csv --still-threshold 3'
c 2 "--still-window" '$F fit rnd.csv --still-window 20'
c 2 "--min-still" '$F fit rnd.csv --min-still 40'
c 2 "--cv-blocks" '$F fit rnd.csv --cv-blocks --folds 0'
c 2 "--cv-shuffle" '$F fit rnd.csv --cv-shuffle --folds 0'
c 2 "" '$F fit rnd.csv --cv-shuffle --cv-blocks'
c 2 "--seed" '$F fit rnd.csv --seed 1 --folds 0'
c 2 "--field" '$F fit rnd.csv --field 48997 --ref-col nope'
c 2 "--wmm" '$F fit rnd.csv --field 48997 --wmm 0,0,0,2025-08-17'
c 2 "--outside" '$F eval cal.json rnd.csv --outside clamp'
c 2 "--outside" '$F apply cal.json rnd.csv --outside error -o o.csv'
c 2 "--outside" '$F apply cal.json rnd.csv --outside bogus -o o.csv'
c 2 "--frame" '$F apply cal.json rnd.csv --frame reference -o o.csv'
c 2 "--frame" '$F apply cal.json rnd.csv --frame sensor -o o.csv'
c 2 "--time-col" '$F apply cal.json rnd.csv --time-col t -o o.csv'
c 2 "--ref-cols" '$F report cal.json coil.csv --ref-cols bx,by,bz --out rep'
c 2 "--lang" '$F export cal.json --lang cobol'
c 2 "--name" '$F export cal.json --lang c --name "a b"'
c 2 "--name" '$F export cal.json --lang c --name "*/"'
c 2 "" '$F fit rnd.csv --model linear --model poly3'
c 2 "" '$F fit rnd.csv --cols x,y,z --cols a,b,c'
c 2 "" '$F fit rnd.csv --json --json'
c 2 "" '$F fit rnd.csv --bogus'
c 2 "" '$F bogus'
c 2 "" '$F fit'
c 2 "" '$F apply cal.json rnd.csv'
c 2 "--samples" '$F simulate --strategy random -n -1 -o o.csv'
c F "" '$F simulate --strategy random -n 0 -o o.csv'
c 2 "-n" '$F simulate -n 100 -o o.csv'
c 2 "--step" '$F simulate --step 0 -o o.csv'
c 2 "--step" '$F simulate --step -60 -o o.csv'
c 2 "--step" '$F simulate --strategy random --step 30 -o o.csv'
c 2 "--noise" '$F simulate --noise 1 -o o.csv'
c 2 "--noise" '$F simulate --strategy coil --noise nan -o o.csv'
c 2 "--noise" '$F simulate --strategy coil --noise -1 -o o.csv'
c 2 "--tempco" '$F simulate --strategy coil --tempco 1,2,3 -o o.csv'
c 0 "" '$F simulate --strategy coil --misalignment -0.5,0.1,0 -o o.csv'
c 0 "" '$F simulate --strategy random -n 100 --temp-range -10,30 -o o.csv'
c 2 "--temp-range" '$F simulate --strategy coil --temp-range 10,30 -o o.csv'
c 2 "--sensor" '$F simulate --sensor nope -o o.csv'
c F "" '$F simulate --strategy coil --directions 0 -o o.csv'
c 2 "-n" '$F simulate --strategy random -n 100000000000 -o o.csv'
c 2 "--directions" '$F simulate --strategy coil --directions -3 -o o.csv'
c 2 "--seed" '$F simulate --seed -1 -o o.csv'
c 2 "--seed" '$F demo --seed -1 --out rep'
c 0 "" '$F simulate --params cal.json --sensor ideal -o o.csv'
c 0 "" '$F simulate --params cal.json -o o.csv'
c 1 "k0_zero.json" '$F simulate --params k0_zero.json -o o.csv'
c 2 "--max-line-bytes" '$F --max-line-bytes -1 fit rnd.csv'
c 0 "" '$F --max-line-bytes 4000000 fit long_line.csv --skip-bad'
# ------------------------------------------------------- calibration files
for f in k0_zero gamma90 angles_huge offset_model version99 version_str format_bad no_params \
    unknown_field units_inject units_newline units_bogus corr_short names_short \
    k_empty offset_nan model_bogus cov_v1 k_inf cal_truncated cal_empty cal_obj cal_arr \
    cal_null cal_nul cal_deep cal_array cal_big cal_dupkey; do
    c 1 "$f.json" "\$F apply $f.json rnd.csv -o o.csv"
done
for f in corr_short names_short units_inject k0_zero cal_deep; do
    c 1 "$f.json" "\$F report $f.json rnd.csv --out rep"
    c 1 "$f.json" "\$F export $f.json --lang c"
    c 1 "$f.json" "\$F eval $f.json rnd.csv"
done
c 0 "" '$F apply cal_bom.json rnd.csv -o o.csv'
c 0 "" '$F apply neg_scale.json rnd.csv -o o.csv'
c 1 "<stdin>" '$F apply - rnd.csv -o o.csv < cal_array.json'
c 1 "" '$F apply - rnd.csv -o o.csv < /dev/zero'
c 1 "" '$F eval /dev/zero rnd.csv'
c 1 "" '$F eval adir rnd.csv'
c 0 "" '$F eval cal3.json rnd.csv'
c 0 "" '$F export cal3.json --lang rust'
c 0 "" '$F apply calT.json warm.csv -o o.csv'
c 2 "--outside" '$F apply calT.json warm.csv --outside bogus -o o.csv'
c 1 "" '$F apply calT.json rnd.csv -o o.csv'
c 2 "" '$F apply calT.json warm.csv --temp-col T --time-col T -o o.csv'

# ------------------------------------ layout, covariates, digits, export, se
# A calibration file whose layout contradicts itself or its covariates, or
# names a site the model does not cover, is refused on read (exit 1,
# naming the file), by every command that reads it.
for f in l_ref_is_col l_cols_ref l_refcols_col l_two_refs l_dup_cols l_empty_col l_wmm_bad \
    l_wmm_lat l_wmm_long l_wmm_inject l_field_neg l_skip_over l_skip_neg l_unknown \
    lT_col_is_cov lT_ref_is_cov; do
    c 1 "$f.json" "\$F apply $f.json rnd.csv -o o.csv"
done
# A site outside the model's dates: refused (exit 1) where the reference is used.
c 1 "layout.wmm" '$F eval l_wmm_date.json rnd.csv'
c 1 "layout.wmm" '$F report l_wmm_date.json rnd.csv --out rep'
for f in l_ref_is_col l_wmm_bad lT_ref_is_cov; do
    c 1 "$f.json" "\$F eval $f.json warm.csv"
    c 1 "$f.json" "\$F report $f.json warm.csv --out rep"
    c 1 "$f.json" "\$F export $f.json --lang c"
done
c 0 "" '$F eval l_wmm_south.json rnd.csv'
c 1 "leaves no header" '$F apply l_skip_huge.json rnd.csv -o o.csv'
c 1 "leaves no header" '$F eval l_skip_huge.json rnd.csv'
# Every echoed name is short and inert: no megabyte, no NUL or escape.
c 1 "no such column" '$F eval l_long_name.json rnd.csv 2>e; rc=$?; cat e >&2; test $(wc -c <e) -lt 400 && exit $rc'
c 1 "no such column" '$F apply l_nul_name.json rnd.csv -o o.csv 2>e; rc=$?; cat e >&2; test "$(tr -d "\000\033" <e)" = "$(cat e)" && exit $rc'
c 1 "99980 more" '$F fit wide_names.csv 2>e; rc=$?; cat e >&2; test $(wc -c <e) -lt 1000 && exit $rc'
c 1 "wmm" '$F apply l_wmm_long.json rnd.csv -o o.csv 2>e; rc=$?; cat e >&2; test $(wc -c <e) -lt 400 && exit $rc'
# Names from the file stay inside the comments of exported code.
c 0 "" '$F export l_inject_name.json --lang c --precision f32 >o.h && ! grep -n "^[^ /].*injected\|^ [^*].*injected" o.h; rm -f o.h'
c 0 "" '$F export lT_inject_cov.json --lang rust --precision f32 >o.rs && ! grep -n "^[^/].*injected" o.rs; rm -f o.rs'
c 0 "" '$F export lT_inject_cov.json --lang c --precision f32 >o.h && ! grep -n "^[^ /].*injected\|^ [^*].*injected" o.h; rm -f o.h'
c 2 "--precision" '$F export cal.json --lang c --precision f16'
c 2 "" '$F export cal.json --lang c --precision f32 --precision f64'
c 2 "--name" '$F export cal.json --lang c --precision f32 --name "x;y"'
# A huge reference or reading: refused with the line, not a hung plot.
c 1 "far outside" '$F eval l_field_huge.json rnd.csv'
c 1 "far outside" '$F report l_field_huge.json rnd.csv --out rep'
c 1 "far outside" '$F report cal.json rnd.csv --field 1e308 --out rep'
c 1 "one_huge.csv:62" '$F report cal.json one_huge.csv --out rep'
c 1 "one_huge.csv:62" '$F eval cal.json one_huge.csv'
# Covariate columns are columns too: no option may read one as another thing.
c 2 "covariate column" '$F apply calT.json warm.csv --cols x,y,T -o o.csv'
c 2 "covariate column" '$F eval calT.json warm.csv --cols x,y,T'
c 2 "covariate column" '$F report calT.json warm.csv --ref-col T --out rep'
c 2 "covariate column" '$F apply calT.json warm.csv --mag-col T -o o.csv'
c 2 "layout.columns" '$F eval calT.json warm.csv --temp-col x'
c 2 "layout.columns" '$F apply calT.json warm.csv --time-col x -o o.csv; test $? = 2 && $F apply calT.json warm.csv --temp-col x -o o.csv'
c 0 "" '$F report calT.json warm.csv --out rep'
c 1 "--outside error" '$F report calT.json hot.csv --outside error --out rep'
c 1 "--outside error" '$F eval calT.json hot.csv --outside error'
c 1 "--outside error" '$F apply calT.json hot.csv --outside error -o o.csv'
c 0 "clamped" '$F report calT.json hot.csv --out rep'
c 1 "'T'" '$F report calT.json rnd.csv --out rep'
c 2 "--outside" '$F report cal.json rnd.csv --outside error --out rep'
# A vector calibration is reported against |B_ref| of its layout's columns.
c 0 "" '$F report calV.json coil_nof.csv --out rep'
c 2 "standard input" '$F report calV.json - --out rep < coil.csv'
c 0 "" '$F eval calV.json coil_nof.csv'
# apply --digits
c 2 "--digits" '$F apply cal.json rnd.csv --digits -1 -o o.csv'
c 2 "--digits" '$F apply cal.json rnd.csv --digits 18 -o o.csv'
c 2 "--digits" '$F apply cal.json rnd.csv --digits nan -o o.csv'
c 2 "--digits" '$F apply cal.json rnd.csv --digits 99999999999999999999999 -o o.csv'
c 2 "" '$F apply cal.json rnd.csv --digits 3 --digits 4 -o o.csv'
c 0 "" '$F apply cal.json rnd.csv --digits 0 -o o.csv && test "$(sed -n 2p o.csv | cut -d, -f6)" = "$(sed -n 2p o.csv | cut -d, -f6 | tr -d .)"'
c 1 "huge_values.csv:2" '$F apply cal.json huge_values.csv --digits 17 -o o.csv'
# fit --se hac|jackknife on few samples: figures or a clear refusal, and
# never iid figures passed off as the method asked for.
c 1 "fewer than" '$F fit one_row.csv --se hac'
c 1 "fewer than" '$F fit one_row.csv --se jackknife'
c 0 "could not be computed" '$F fit tiny15.csv --se jackknife --folds 0 --force'
c A "" '$F fit tiny15.csv --se hac --folds 0 --force'
c A "" '$F fit tiny30.csv --se jackknife --model poly3 --folds 0 --force'
c A "" '$F fit tiny30.csv --se hac --model poly3 --folds 0 --force'

echo "adversarial: $total cases, $((total - failed)) passed, $failed failed"
[ $failed -eq 0 ]
