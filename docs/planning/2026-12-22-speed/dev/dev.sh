#!/usr/bin/env bash
# Dev set, before and after alternating problem by problem (one bench at a time):
#   s3f bench --planner 's3f-rrt*' --problems ONE --time 10 --seed $((1 + i))
set -e
cd "${DEV_DIR:-data/speed}"
mkdir -p dev/one dev/before dev/after
grep -v '^#' dev-trailer/problems.txt | grep -v '^$' > dev/lines.txt
i=0
while read -r line; do
  echo "$line" | sed 's#^map_#../../dev-trailer/map_#' > dev/one/p$i.txt
  for b in before after; do
    bin=./s3f-before; [ $b = after ] && bin=./s3f-after
    (cd dev/one && ../../$bin bench --planner 's3f-rrt*' --problems p$i.txt --time 10 --seed $((1 + i)) --out ../$b/p$i.csv > /dev/null 2>&1)
    echo "$(date +%T) $b p$i $(uptime | sed 's/.*average: //') $(tail -1 dev/$b/p$i.csv)"
  done
  i=$((i + 1))
done < dev/lines.txt
