# Throughput against batch size (one stream) and against streams (batches
# of 256), from ccbeta-bench's CSV (target,workload,test,streams,batch,
# metric,value). Run by bench/run_bench.sh --plot=FILE.png:
#   gnuplot -e "csv='var/bench.csv'; out='var/bench.png'" bench/plot_bench.gp
set terminal pngcairo size 1400,560 font ",10"
set output out
set datafile separator ","
set key top left
set yrange [1e4:*]
set logscale y
set format y "10^{%T}"
set ylabel "updates acknowledged per second"
set grid
workloads = "small/uniform small/skewed big/uniform big/skewed"
# The rows of one target and workload for one test; x is column 4 or 5.
rows(who, w, by, fixed) = sprintf("< awk -F, '$1==\"%s\" && $2==\"%s\" && $3==\"throughput\" && $6==\"updates_per_s\" && $%d==%d' '%s'", who, w, (by == 5 ? 4 : 5), fixed, csv)

set multiplot layout 1,2 title "ccbeta-bench: ccbetad beside a bare gRPC echo of the same messages and Redis+Lua (2 cores, loopback)"
set title "one stream, against batch size"
set logscale x 2
set xlabel "updates per batch"
plot rows("echo", "", 5, 1) using 5:7 with linespoints lw 2 lc rgb "black" title "bare gRPC echo", \
     for [i=1:4] rows("ccbetad", word(workloads, i), 5, 1) using 5:7 with linespoints lw 2 lc i \
         title "ccbetad ".word(workloads, i), \
     for [i=1:4] rows("redis_lua", word(workloads, i), 5, 1) using 5:7 with linespoints dt 2 lc i \
         title "Redis+Lua ".word(workloads, i)
set title "batches of 256, against concurrent streams"
set key bottom right
set xlabel "streams"
plot rows("echo", "", 4, 256) using 4:7 with linespoints lw 2 lc rgb "black" title "bare gRPC echo", \
     for [i=1:4] rows("ccbetad", word(workloads, i), 4, 256) using 4:7 with linespoints lw 2 lc i \
         title "ccbetad ".word(workloads, i)
unset multiplot
