-- ccBeta as a Redis Lua script: what a user might build instead of ccbetad.
-- The same rule as core/step_size_rule.h (the paper's defaults:
-- k = 0.9, beta in [0.01, 1], sign normalisation, cc weighting) and the same
-- variance update as the core's kernel. Each entry's state is one packed
-- string in the hash KEYS[1]: estimate, beta, cc, variance, count and the
-- rule's three sums.
--
--   EVALSHA sha 1 TABLE key1 value1 key2 value2 ...
--
-- applies the pairs in order and returns each new estimate as a string
-- (Redis would truncate a Lua number to an integer).
local k, min_beta, max_beta = 0.9, 0.01, 1.0
local out = {}
for i = 1, #ARGV, 2 do
  local key, z = ARGV[i], tonumber(ARGV[i + 1])
  local packed = redis.call('HGET', KEYS[1], key)
  local q, beta, cc, var, n, sse, sp, prev = 0, 0, 0, 0, 0, 0, 0, 0
  if packed then
    q, beta, cc, var, n, sse, sp, prev = struct.unpack('dddddddd', packed)
  end
  local d = z - q
  local e = (d > 0 and 1) or (d < 0 and -1) or 0
  local previous_sse = sse
  sse = k * sse + e * e
  sp = k * sp + e * prev
  prev = e
  local denominator = sse * previous_sse
  if denominator > 0 then cc = sp / math.sqrt(denominator) else cc = 1 end
  beta = math.min(math.max(math.max(cc, 0) * max_beta, min_beta), max_beta)
  q = q + beta * d
  var = (1 - beta) * (var + beta * d * d)
  n = n + 1
  redis.call('HSET', KEYS[1], key, struct.pack('dddddddd', q, beta, cc, var, n, sse, sp, prev))
  out[#out + 1] = string.format('%.17g', q)
end
return out
